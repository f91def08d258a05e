"""The target as the positioning pipeline sees it: training views and features for the shipped classifier.

:class:`TargetViewDataset` renders the first frame of random scenes
(:func:`~dkpos.sim.scene.sample_scenes`, the arm at its start pose) through the
pipeline's own camera, cropped to a window around the target;
:func:`target_view_features` segments the target from those frames with
``dkpos.vision.segment_target``, as the pipeline does, and measures the 7 shape
features of the region: the inputs the pipeline hands its classifier.
"""

from __future__ import annotations

from dataclasses import replace

import torch
from torch import Tensor
from torch.utils.data import Dataset

from dkpos.geometry.camera import KinectV1, project
from dkpos.geometry.transforms import invert, transform_points
from dkpos.kinematics import paper_arm
from dkpos.sim.renderer import Renderer
from dkpos.sim.scene import Instance, SceneBatch, sample_scenes, scene_seed
from dkpos.sim.sensor import SensorModel
from dkpos.vision.config import SegmentConfig
from dkpos.vision.shape import shape_features
from dkpos.vision.target import segment_target

__all__ = ["TargetViewDataset", "target_view_features"]


class TargetViewDataset(Dataset):
    """The target as the positioning pipeline first sees it: frame 0 of random scenes, cropped.

    Scene ``i`` of ``sample_scenes(n, seed)`` (or of ``scenes``) is rendered with the arm at its
    start pose (``trajectory[0]``, the closed loop's first frame) by a :class:`~dkpos.sim.Renderer`
    whose camera is the full Kinect camera cropped to a ``window x window`` block centred on
    the target centroid's pixel (clamped inside the frame): the same pixels, sensor noise and
    arm the full frame holds there, at a small fraction of the cost. Item ``i`` is a dict:
    ``image`` uint8 ``(3,W,W)``, ``mask`` bool ``(1,W,W)`` (the target's true visible pixels),
    ``label`` int (index into :data:`~dkpos.types.TARGET_CLASSES`) and ``origin`` ``(2,)`` int64,
    the crop's top-left pixel ``(u0, v0)`` in the full frame. Everything is rendered on
    construction; the stacked tensors are ``images``, ``masks``, ``labels``, ``origins``.

    What the crop leaves out: anything outside the window (a darker region elsewhere in the
    frame that the pipeline's largest-component rule would prefer).

    Args:
        n: number of scenes (ignored when ``scenes`` is given).
        seed: ``sample_scenes`` seed; the sensor noise of item ``i`` is seeded by ``seed`` and ``i``.
        window: crop side in pixels (160 holds the largest target of ``sample_scenes`` at its
            nearest, about 100 pixels across, with the median/morphology margins).
        scenes: explicit scenes (e.g. the evaluation's one-scene-per-seed draws) instead.
        camera: the full camera (default Kinect v1 at 640x480).
        sensor: the sensor model (default :class:`~dkpos.sim.sensor.SensorModel`).
        arm: the arm chain (default the paper's).
        progress: show a progress bar.
    """

    def __init__(
        self,
        n: int = 1000,
        seed: int = 0,
        window: int = 160,
        scenes: list | None = None,
        camera: KinectV1 | None = None,
        sensor: SensorModel | None = None,
        arm=None,
        progress: bool = False,
    ) -> None:
        camera = camera if camera is not None else KinectV1()
        side = min(camera.width, camera.height)
        if isinstance(window, bool) or not isinstance(window, int) or not 16 <= window <= side:
            raise ValueError(f"window: expected an int in [16, {side}], got {window!r}")
        if scenes is None:
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise ValueError(f"n: expected an int >= 1, got {n!r}")
            if arm is None:
                arm = paper_arm()
            scenes = sample_scenes(n, seed, camera=camera, chain=arm)
        elif len(scenes) == 0:
            raise ValueError("scenes: expected at least one scene")
        if any(s.trajectory is None or s.T_base_cam is None for s in scenes):
            raise ValueError("scenes: every scene needs a camera pose and a trajectory (its start pose)")
        self.seed = int(seed)
        self.window = window
        self.scenes = list(scenes)
        batch = SceneBatch.from_scenes(self.scenes)
        tc = project(transform_points(invert(batch.T_base_cam), batch.tc_base), camera)  # (N,2)
        half = window // 2
        u0 = (tc[:, 0].round().long() - half).clamp(0, camera.width - window)
        v0 = (tc[:, 1].round().long() - half).clamp(0, camera.height - window)
        self.origins = torch.stack([u0, v0], -1)
        self.labels = batch.target_class.to(torch.int64).clone()
        images, masks = [], []
        it = range(len(self.scenes))
        if progress:
            from tqdm.auto import tqdm

            it = tqdm(it, desc="target views", unit="scene")
        # One crop camera per scene: a Python loop over scenes while building the data set, not a hot path.
        for i in it:
            crop = replace(
                camera,
                width=window,
                height=window,
                cx=camera.cx - float(u0[i]),
                cy=camera.cy - float(v0[i]),
            )
            renderer = Renderer(camera=crop, sensor=sensor, arm=arm)
            one = SceneBatch.from_scenes([self.scenes[i]])
            g = torch.Generator().manual_seed(self.seed * 1_000_003 + i)
            frame = renderer.render(one, one.trajectory[:, 0], generator=g)
            images.append(frame.rgb)
            masks.append(frame.ground_truth["instance"] == int(Instance.TARGET))
        self.images = torch.cat(images)
        self.masks = torch.cat(masks)

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def __getitem__(self, i: int) -> dict:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} samples")
        return {
            "image": self.images[i],
            "mask": self.masks[i],
            "label": int(self.labels[i]),
            "origin": self.origins[i],
        }


def target_view_features(
    n: int,
    seed: int,
    segment: SegmentConfig,
    style: str = "batch",
    window: int = 160,
    progress: bool = False,
) -> dict[str, Tensor]:
    """The 7 shape features of targets segmented the way the positioning pipeline segments them.

    Renders the :class:`TargetViewDataset` views of ``n`` scenes, segments the target with
    ``dkpos.vision.segment_target`` under ``segment`` (the pipeline's: ``PipelineConfig().vision.segment``)
    and measures the region with ``dkpos.vision.shape_features``, 50 views at a time. A view where
    nothing is segmented is invalid.

    Args:
        n: number of scenes.
        seed: the scenes' seed.
        segment: the segmentation settings.
        style: ``"batch"``: the scenes of ``sample_scenes(n, seed)``; ``"evaluate"``: scene ``i`` is
            ``sample_scenes(1, seed=scene_seed(seed, i))[0]``, as ``dkpos evaluate`` draws them.
        window: crop side (pixels).
        progress: show a progress bar while rendering.

    Returns:
        ``features (N,7)`` float64, ``labels (N,)`` int64, ``valid (N,)`` bool and ``kind_id (N,)``
        int64, the scene index.
    """
    if style not in ("batch", "evaluate"):
        raise ValueError(f"style: expected 'batch' or 'evaluate', got {style!r}")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n: expected an int >= 1, got {n!r}")
    if not isinstance(segment, SegmentConfig):
        raise TypeError(f"segment: expected a dkpos.vision.SegmentConfig, got {type(segment).__name__}")
    scenes = [sample_scenes(1, seed=scene_seed(seed, i))[0] for i in range(n)] if style == "evaluate" else None
    ds = TargetViewDataset(n, seed, window=window, scenes=scenes, progress=progress)
    feats, valids = [], []
    for s in range(0, len(ds), 50):
        mask, found, _ = segment_target(ds.images[s : s + 50], segment)
        f, v = shape_features(mask)
        feats.append(f.to(torch.float64))
        valids.append(v.to(torch.bool) & found)
    return {
        "features": torch.cat(feats),
        "labels": ds.labels.clone(),
        "valid": torch.cat(valids),
        "kind_id": torch.arange(len(ds), dtype=torch.int64),
    }
