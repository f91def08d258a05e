"""A segmented region that cannot be a target (a floor, a carpet, a table top, a speck) is reported as
``target_implausible`` and not positioned on; a target-sized object is plausible (the RGB-D segmentation's
``NO_PLAUSIBLE`` frames are checked in tests/pipeline/test_target_rgbd.py, the pipeline's status in
tests/pipeline/test_statuses.py).

The size ranges are the tabletop segmentation's (``target.tabletop.width_range_m``, ``height_range_m``)."""

import numpy as np
import pytest
import torch

from dkpos.geometry import TabletopConfig
from dkpos.pipeline.config import PipelineConfig
from dkpos.pipeline.target import TargetStage, region_plausible
from dkpos.recognition.classifier import load_default_classifier

from ._real import real_frames


def _box_surface(sides, n=3000, seed=0, up=(0.0, -0.6, -0.8)):
    """Points on the camera-facing faces of a box (m) standing along ``up``, 1.2 m in front of the camera."""
    rng = np.random.default_rng(seed)
    up = np.asarray(up) / np.linalg.norm(up)
    e1 = np.cross(up, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    local = (rng.random((n, 3)) - 0.5) * np.asarray(sides)
    local[: n // 2, 1] = -sides[1] / 2  # the front face and the top: what a camera sees of a box
    local[n // 2 :, 2] = sides[2] / 2
    p = local @ np.stack([e1, e2, up]) + np.array([0.0, 0.1, 1.2])
    return torch.tensor(p), torch.tensor(up)


@pytest.mark.parametrize("with_up", [True, False])
def test_region_plausible_takes_objects_and_rejects_surfaces_and_specks(with_up):
    cfg = TabletopConfig()
    w_hi, h_hi = cfg.width_range_m[1], cfg.height_range_m[1]
    cases = {  # (sides: footprint long, footprint short, height), plausible
        "can": ((0.07, 0.07, 0.12), True),
        "tall carton": ((0.09, 0.09, 0.30), True),
        "largest box": ((0.95 * w_hi, 0.95 * w_hi, 0.95 * h_hi), True),
        "floor patch": ((1.2, 0.8, 0.01), False),
        "table top": ((0.8, 0.6, 0.03), False),
        "speck": ((0.008, 0.008, 0.008), False),
    }
    pts, ups = zip(*(_box_surface(s, seed=i) for i, (s, _) in enumerate(cases.values())))
    points, up = torch.stack(pts), torch.stack(ups)
    valid = torch.ones(points.shape[:2], dtype=torch.bool)
    got = region_plausible(points, valid, cfg, up if with_up else None)
    assert dict(zip(cases, got.tolist())) == {k: v for k, (_, v) in cases.items()}
    # a region with fewer than 3 points is not judged: it has no cloud, and the stage says "not found"
    valid[:, 2:] = False
    assert region_plausible(points, valid, cfg, up if with_up else None).all()


@pytest.mark.parametrize("name", ["pcl", "tum"])
def test_the_paper_segmentation_on_a_real_frame_never_positions_on_the_floor(name, tmp_path):
    """The paper's dark-target threshold takes the carpet (PCL) or the floor (TUM) as its region: the stage
    says so instead of handing the floor on as the target."""
    seq = real_frames(name, tmp_path)
    cfg = PipelineConfig()
    stage = TargetStage(cfg.vision, cfg.target, load_default_classifier())
    est = stage(seq.rgb[:, 0], seq.metric_depth(torch.float32)[:, 0], seq.camera)
    # on these two captures the region is the floor: a tenth of the frame or more, reported implausible, no cloud
    assert bool(est.found[0]) and int(est.mask.sum()) > 0.1 * est.mask[0, 0].numel()
    assert bool(est.implausible[0]) and not bool(est.ok[0]) and not bool(est.valid.any())
