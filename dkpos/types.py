"""Data containers shared by the stages: what the simulator renders, what the
recording readers return, and what the pipeline consumes.

Keeping one container for simulated and recorded data is what lets the same
pipeline run on both (the simulator is a default, not a wall).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import torch
from torch import Tensor

from dkpos._checks import check_shape
from dkpos.geometry.camera import KinectV1, check_metric_depth, raw_depth_table

__all__ = ["TARGET_CLASSES", "RGBDSequence", "BATCH_META_KEYS", "check_ground_truth", "select_meta"]

#: Target classes in the paper's order (its output vector {cylinder, square, spherical}).
#: Integer labels everywhere in dkpos index this tuple.
TARGET_CLASSES: tuple[str, str, str] = ("cylinder", "box", "sphere")

#: Largest valid Kinect v1 raw reading (11 bits; 2047 itself means "no reading").
RAW_DEPTH_MAX = 2047

#: ``meta`` keys that describe the rows of one batch (checked against it, indexed by ``select``);
#: a recording's stored meta never supplies them.
BATCH_META_KEYS = ("frame_indices", "follows_previous", "frame_valid", "sequences")

# Documented ground-truth keys: their shape after (B,) ("T" the frame count, "H"/"W" the image, None any size).
_GT_SHAPES: dict[str, tuple] = {
    "q": ("T", None),
    "eec_base": ("T", 3),
    "eec_px": ("T", 2),
    "tc_base": (3,),
    "tc_px": (2,),
    "target_class": (),
    "T_base_cam": (4, 4),
    "depth": ("T", 1, "H", "W"),
    "instance": ("T", 1, "H", "W"),
}


def check_ground_truth(ground_truth: object, B: int, T: int, H: int, W: int, name: str = "ground_truth") -> None:
    """Check a ground-truth mapping against a ``(B,T,...,H,W)`` batch (the keys of :class:`RGBDSequence`).

    Every value is a tensor with the leading batch dimension ``B``; the
    documented keys have their documented shape, ``target_class`` holds
    indices into :data:`TARGET_CLASSES`. Values are not checked for NaN:
    truth may be missing for one sequence (NaN) without sinking the batch.

    Raises:
        TypeError, ValueError: naming ``name[key]`` and what was expected.
    """
    if not isinstance(ground_truth, dict):
        raise TypeError(f"{name}: expected a dict of tensors, got {type(ground_truth).__name__}")
    sizes = {"T": T, "H": H, "W": W}
    for key, value in ground_truth.items():
        where = f"{name}[{key!r}]"
        if not isinstance(key, str):
            raise TypeError(f"{name}: expected str keys, got {type(key).__name__}")
        if not isinstance(value, Tensor):
            raise TypeError(f"{where}: expected a tensor, got {type(value).__name__}")
        if value.dim() == 0 or value.shape[0] != B:
            raise ValueError(f"{where}: expected a leading batch dimension of {B}, got {tuple(value.shape)}")
        tail = _GT_SHAPES.get(key)
        if tail is None:
            continue
        want = (B, *(sizes.get(d, d) if isinstance(d, str) else d for d in tail))
        if value.dim() != len(want) or any(w is not None and s != w for s, w in zip(value.shape, want)):
            shown = "(" + ",".join("n" if w is None else str(w) for w in want) + ")"
            raise ValueError(f"{where}: expected {shown}, got {tuple(value.shape)}")
        if key == "target_class":
            if value.is_floating_point() or value.is_complex() or value.dtype == torch.bool:
                raise TypeError(f"{where}: expected integer class indices, got {value.dtype}")
            if value.numel() and value.device.type != "meta":
                lo, hi = int(value.min()), int(value.max())
                if lo < 0 or hi >= len(TARGET_CLASSES):
                    raise ValueError(
                        f"{where}: expected indices into TARGET_CLASSES (0..{len(TARGET_CLASSES) - 1}), "
                        f"got values in [{lo}, {hi}]"
                    )


def select_meta(meta: dict, batch_size: int, index) -> dict:
    """A copy of ``meta`` for the sequences ``index`` (as :meth:`RGBDSequence.select`) of a batch of
    ``batch_size``: the per-sequence keys (``(B,T)`` frame numbers, ``frame_valid``, ``sequences``) indexed."""
    meta = dict(meta)
    for key in ("frame_indices", "follows_previous", "frame_valid"):
        v = meta.get(key)
        if isinstance(v, Tensor) and v.dim() == 2:
            meta[key] = v[index]
    if isinstance(meta.get("sequences"), list):
        rows = torch.arange(batch_size)[index].reshape(-1).tolist()
        meta["sequences"] = [meta["sequences"][i] for i in rows]
    return meta


def _is_int_dtype(dtype: torch.dtype) -> bool:
    return not dtype.is_floating_point and not dtype.is_complex and dtype != torch.bool


def _check_batch_meta(meta: dict, B: int, T: int) -> None:
    """The batch-row keys of ``meta`` (:data:`BATCH_META_KEYS`), when present, fit a ``(B,T)`` batch."""
    for key in ("frame_indices", "follows_previous", "frame_valid"):
        if key not in meta:
            continue
        v, where = meta[key], f"meta[{key!r}]"
        if not isinstance(v, Tensor):
            raise TypeError(f"{where}: expected a tensor, got {type(v).__name__}")
        shapes = [(B, T)] if key == "frame_valid" else [(T,), (B, T)]
        if tuple(v.shape) not in shapes:
            raise ValueError(f"{where}: expected {' or '.join(map(str, shapes))}, got {tuple(v.shape)}")
        if key == "frame_indices":
            if not _is_int_dtype(v.dtype):
                raise TypeError(f"{where}: expected integer frame numbers, got {v.dtype}")
            rows = v.reshape(-1, T).to(torch.int64)
            if rows.numel() and rows.device.type != "meta":
                valid = rows >= 0
                after_pad = (~valid[:, :-1]) & valid[:, 1:]  # -1 marks padding, only after the last frame
                late = (rows[:, 1:] <= rows[:, :-1]) & valid[:, 1:]
                if bool((rows < -1).any() or after_pad.any() or late.any()):
                    raise ValueError(
                        f"{where}: expected increasing frame numbers >= 0 (-1 for trailing padding), "
                        f"got {rows.tolist()!s:.200}"
                    )
        elif v.dtype != torch.bool:
            raise TypeError(f"{where}: expected bool, got {v.dtype}")
    if "sequences" in meta:
        v = meta["sequences"]
        if not isinstance(v, list) or len(v) != B:
            raise ValueError(f"meta['sequences']: expected a list of {B} per-sequence metas, got {v!r:.100}")


@dataclass
class RGBDSequence:
    """A batch of RGB-D sequences: Kinect v1 RGB + raw depth, or RGB + metric depth.

    The depth is carried in one of two forms, exactly one of them given:
    ``raw_depth`` (the Kinect's 11-bit readings, what the simulator and the
    libfreenect and native recordings hold) or ``depth`` (metres, what TUM
    RGB-D folders and point clouds hold; converting them to raw would round
    to the raw steps and drop what the raw model cannot express).
    :meth:`metric_depth` gives metres either way.

    Every field is checked on construction (``ValueError``/``TypeError``
    naming it); a field assigned later is not rechecked.

    Attributes:
        rgb: ``(B,T,3,H,W)``, uint8 in [0,255] (what a Kinect delivers; the
            hard vision path works on it directly) or float in [0,1] (finite).
            ``B = 0`` (an empty batch) is allowed, ``T = 0`` and empty images
            are not.
        raw_depth: ``(B,T,1,H,W)`` integer (int64 from the readers and the
            simulator), raw 11-bit readings in [0, 2047], 2047 = none; on
            ``rgb``'s device; ``None`` when ``depth`` is given. Needs a camera
            whose depth model converts raw readings (``camera.depth.is_raw``).
        camera: the depth camera model (intrinsics and depth model); its
            ``width x height`` is the frames' ``W x H``.
        fps: frame rate, a finite number > 0 (the Kinect v1 streams at 30 Hz).
        timestamps: ``(B,T)`` float seconds (finite), or ``None`` for
            ``arange(T) / fps``. Not required to increase: the readers report
            times that do not (``meta["non_increasing_times"]``).
        ground_truth: optional per-sequence truth, keyed by name. Keys used
            across dkpos (all SI, base frame unless named otherwise):

            - ``"q"`` ``(B,T,n)`` joint angles (rad)
            - ``"eec_base"`` ``(B,T,3)`` end-effector centre (m)
            - ``"eec_px"`` ``(B,T,2)`` end-effector centre in pixels (u, v)
            - ``"tc_base"`` ``(B,3)`` target centroid (m)
            - ``"tc_px"`` ``(B,2)`` target centroid in pixels (u, v)
            - ``"target_class"`` ``(B,)`` int64 index into :data:`TARGET_CLASSES`
            - ``"T_base_cam"`` ``(B,4,4)`` camera pose
            - ``"depth"`` ``(B,T,1,H,W)`` true metric depth (m), NaN for no surface
            - ``"instance"`` ``(B,T,1,H,W)`` int64 object ids (see ``dkpos.sim``)

            Each value has the leading batch dimension; these keys have these
            shapes (:func:`check_ground_truth`).
        meta: free-form per-batch information (source paths, scene seeds).
            Keys with a meaning across dkpos:

            - ``"frame_indices"`` ``(T,)`` or ``(B,T)`` int64: the recording's
              own frame number of each frame. The readers always set it: a
              skipped corrupt frame leaves a gap (``[0, 1, 3, ...]``), the
              frames after it keep their numbers. ``-1`` marks padding
              (``meta["frame_valid"]`` ``False``). Absent: ``arange(T)``; read
              it with :meth:`frame_indices`.
            - ``"follows_previous"`` ``(T,)`` or ``(B,T)`` bool: frame ``t``
              directly follows frame ``t - 1`` of the recording (``False`` at
              ``t = 0``, after a gap and on padding); anything that needs
              consecutive frames (three-frame differencing) restarts where it
              is ``False``. Absent: derived from the frame numbers; read it
              with :meth:`follows_previous`.
            - ``"frame_valid"`` ``(B,T)`` bool: ``False`` on padded frames of a
              batch of recordings of unequal length.
            - ``"sequences"``: a list of ``B`` per-sequence metas of a stacked batch.
            - ``"skipped_frames"``: the frames a reader skipped
              (``{"frame", "file", "reason"}``), ``"source"``, ``"format"``.

            :meth:`select` indexes the per-sequence keys with the batch.
        depth: ``(B,T,1,H,W)`` float metric depth (m; float32 from the
            readers), NaN = no reading, every reading in ``(0, 100]`` m
            (:func:`~dkpos.geometry.camera.check_metric_depth`); on ``rgb``'s
            device; ``None`` when ``raw_depth`` is given.
    """

    rgb: Tensor
    raw_depth: Tensor | None = None
    camera: KinectV1 = field(default_factory=KinectV1)
    fps: float = 30.0
    timestamps: Tensor | None = None
    ground_truth: dict[str, Tensor] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    depth: Tensor | None = None

    def __post_init__(self) -> None:
        check_shape("rgb", self.rgb, ["B", "T", 3, "H", "W"], expected="(B,T,3,H,W)")
        if (self.raw_depth is None) == (self.depth is None):
            got = "neither" if self.raw_depth is None else "both"
            raise ValueError(
                f"raw_depth, depth: expected exactly one of them (raw 11-bit readings or metric depth in m), got {got}"
            )
        name, frames = ("raw_depth", self.raw_depth) if self.raw_depth is not None else ("depth", self.depth)
        if not isinstance(frames, Tensor):
            raise TypeError(f"{name}: expected a tensor, got {type(frames).__name__}")
        check_shape(name, frames, ["B", "T", 1, "H", "W"], expected="(B,T,1,H,W)")
        B, T, _, H, W = self.rgb.shape
        if frames.shape != (B, T, 1, H, W):
            raise ValueError(f"{name}: expected {(B, T, 1, H, W)} to match rgb, got {tuple(frames.shape)}")
        if T == 0:
            raise ValueError("rgb: expected at least one frame, got an empty sequence")
        if H == 0 or W == 0:
            raise ValueError(f"rgb: expected images of at least 1x1 pixels, got {W}x{H}")
        if self.rgb.dtype != torch.uint8 and not self.rgb.is_floating_point():
            raise TypeError(f"rgb: expected uint8 in [0,255] or float in [0,1], got {self.rgb.dtype}")
        if self.raw_depth is not None and not _is_int_dtype(self.raw_depth.dtype):
            hint = " (metric depth in m goes in as depth=)" if self.raw_depth.is_floating_point() else ""
            raise TypeError(f"raw_depth: expected integer raw readings, got {self.raw_depth.dtype}{hint}")
        if self.depth is not None and not self.depth.is_floating_point():
            raise TypeError(
                f"depth: expected float metric depth (m, NaN = no reading), got {self.depth.dtype} "
                "(integer raw Kinect readings go in as raw_depth=)"
            )
        if frames.device != self.rgb.device:
            raise ValueError(f"{name}: expected rgb's device {self.rgb.device}, got {frames.device}")
        if self.rgb.numel() and self.rgb.device.type != "meta":
            if self.rgb.is_floating_point():
                lo, hi = torch.aminmax(self.rgb.detach())
                if not (float(lo) >= 0.0 and float(hi) <= 1.0):  # NaN fails both
                    raise ValueError(
                        f"rgb: expected float values in [0,1] (uint8 for 0..255), got values in "
                        f"[{float(lo):.4g}, {float(hi):.4g}]{' or NaN' if bool(self.rgb.isnan().any()) else ''}"
                    )
            if self.raw_depth is not None:
                raw = self.raw_depth
                if raw.dtype not in (torch.uint8, torch.int8, torch.int16, torch.int32, torch.int64):
                    raw = raw.to(torch.int64)  # torch has no aminmax for uint16/32/64
                lo, hi = torch.aminmax(raw)
                if int(lo) < 0 or int(hi) > RAW_DEPTH_MAX:
                    raise ValueError(
                        f"raw_depth: expected 11-bit raw readings in [0, {RAW_DEPTH_MAX}], "
                        f"got values in [{int(lo)}, {int(hi)}]"
                    )
        if self.depth is not None:
            check_metric_depth("depth", self.depth)
        if not isinstance(self.camera, KinectV1):
            raise TypeError(f"camera: expected a KinectV1, got {type(self.camera).__name__}")
        if self.raw_depth is not None and not self.camera.depth.is_raw:
            raise ValueError(
                f"camera: its depth model is {self.camera.depth.kind!r} (a metric depth image's units), which "
                "does not convert 11-bit raw_depth; give metric depth as depth=, or a raw (tan/inverse) depth model"
            )
        if (self.camera.height, self.camera.width) != (H, W):
            raise ValueError(
                f"camera: expected a camera of the frame size {W}x{H}, got {self.camera.width}x{self.camera.height} "
                "(dkpos.sim.renderer.downscaled_camera / dkpos.io.recording.rescale_camera scale one)"
            )
        fps = self.fps
        if isinstance(fps, bool) or not isinstance(fps, numbers.Real) or not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps: expected a finite frame rate > 0 (Hz), got {fps!r}")
        self.fps = float(fps)
        if self.timestamps is not None:
            check_shape("timestamps", self.timestamps, [B, T], expected=f"({B},{T})")
            if not self.timestamps.is_floating_point():
                raise TypeError(f"timestamps: expected float seconds, got {self.timestamps.dtype}")
            if self.timestamps.device.type != "meta" and not bool(torch.isfinite(self.timestamps).all()):
                raise ValueError("timestamps: expected finite times (s), got NaN or inf")
        check_ground_truth(self.ground_truth, B, T, H, W)
        if not isinstance(self.meta, dict):
            raise TypeError(f"meta: expected a dict, got {type(self.meta).__name__}")
        _check_batch_meta(self.meta, B, T)

    @property
    def batch_size(self) -> int:
        return self.rgb.shape[0]

    @property
    def num_frames(self) -> int:
        return self.rgb.shape[1]

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W)"""
        return self.rgb.shape[-2], self.rgb.shape[-1]

    def frame_indices(self) -> Tensor:
        """``(B,T)`` int64: each frame's number in its recording (``meta["frame_indices"]``, else ``arange(T)``);
        ``-1`` on padding."""
        v = self.meta.get("frame_indices")
        if v is None:
            return torch.arange(self.num_frames, dtype=torch.int64).expand(self.batch_size, -1)
        v = v.to(torch.int64)
        return v.expand(self.batch_size, -1) if v.dim() == 1 else v

    def follows_previous(self) -> Tensor:
        """``(B,T)`` bool: frame ``t`` directly follows frame ``t - 1`` of its recording (``False`` at ``t = 0``,
        after a skipped frame and on padding); ``meta["follows_previous"]``, else from :meth:`frame_indices`."""
        v = self.meta.get("follows_previous")
        if v is not None:
            return v.expand(self.batch_size, -1) if v.dim() == 1 else v
        idx = self.frame_indices()
        out = torch.zeros(idx.shape, dtype=torch.bool)
        out[:, 1:] = (idx[:, 1:] == idx[:, :-1] + 1) & (idx[:, :-1] >= 0)
        return out

    def times(self) -> Tensor:
        """``(B,T)`` timestamps in seconds (from ``fps`` when none were recorded)."""
        if self.timestamps is not None:
            return self.timestamps
        t = torch.arange(self.num_frames, dtype=torch.float64) / self.fps
        return t.expand(self.batch_size, -1)

    def rgb_float(self, dtype: torch.dtype = torch.float32) -> Tensor:
        """``rgb`` as float in [0,1]."""
        if self.rgb.is_floating_point():
            return self.rgb.to(dtype)
        return self.rgb.to(dtype) / 255.0

    @property
    def is_metric(self) -> bool:
        """The depth is carried in metres (``depth``), not as raw readings (``raw_depth``)."""
        return self.depth is not None

    def metric_depth(self, dtype: torch.dtype = torch.float32) -> Tensor:
        """``(B,T,1,H,W)`` depth in metres, NaN = no reading, as ``dtype``.

        ``depth`` itself when the sequence carries metres (no copy when it has ``dtype``); raw readings
        converted with ``camera``'s depth model (through a 2048-entry table computed in float64, so
        each reading gives the correctly rounded metres of the model).
        """
        if self.depth is not None:
            return self.depth.to(dtype)
        table = raw_depth_table(self.camera, dtype).to(self.raw_depth.device)
        return table[self.raw_depth.to(torch.int64).clamp(0, RAW_DEPTH_MAX)]

    def to(self, device) -> RGBDSequence:
        """The sequence on ``device``: frames, timestamps and ground-truth tensors moved (meta as it is)."""

        def move(x: Tensor | None) -> Tensor | None:
            return None if x is None else x.to(device)

        gt = {k: v.to(device) for k, v in self.ground_truth.items()}
        raw, depth, ts = move(self.raw_depth), move(self.depth), move(self.timestamps)
        return RGBDSequence(move(self.rgb), raw, self.camera, self.fps, ts, gt, dict(self.meta), depth)

    def select(self, index) -> RGBDSequence:
        """A sub-batch (``index`` a slice, list or bool/int tensor over B); per-sequence meta
        (``(B,T)`` frame numbers, ``frame_valid``, ``sequences``) is indexed with it."""
        gt = {k: v[index] for k, v in self.ground_truth.items()}
        ts = None if self.timestamps is None else self.timestamps[index]
        meta = select_meta(self.meta, self.batch_size, index)
        raw = None if self.raw_depth is None else self.raw_depth[index]
        depth = None if self.depth is None else self.depth[index]
        return RGBDSequence(self.rgb[index], raw, self.camera, self.fps, ts, gt, meta, depth)
