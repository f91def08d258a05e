"""The RGB-D target stage (``target.segmentation = "rgbd"``) on the real captures of tests/data/real: on every frame
it reports a plausible target standing on a support plane, or none; never the floor, a wall or the whole desk.

The references are the captures themselves: the floor/carpet/desk is the dominant plane (Open3D's
``segment_plane`` on the same cloud), so a target mask that is mostly plane inliers, or a large share of the
frame, is the failure these tests exist to catch."""

from dataclasses import replace

import numpy as np
import open3d as o3d
import pytest
import torch

from dkpos.geometry import backproject
from dkpos.geometry.tabletop import TabletopStatus
from dkpos.pipeline.config import PipelineConfig
from dkpos.pipeline.target import TargetStage
from dkpos.recognition.classifier import load_default_classifier

from ._real import real_frames


def _stage():
    cfg = PipelineConfig()
    # real frames come without the robot, so without its up axis: the plane is the dominant one
    target = replace(cfg.target, segmentation="rgbd", tabletop=replace(cfg.target.tabletop, plane_select="dominant"))
    return TargetStage(cfg.vision, target, load_default_classifier())


def _open3d_plane(depth, camera):
    """Open3D's dominant plane of the frame (the floor, carpet or desk) and its inlier mask ``(H,W)``."""
    cloud = backproject(depth[None, None].double(), camera).reshape(-1, 3).numpy()
    ok = np.isfinite(cloud).all(1)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud[ok]))
    o3d.utility.random.seed(0)
    _, inl = pc.segment_plane(distance_threshold=0.01, ransac_n=3, num_iterations=1000)
    mask = np.zeros(len(cloud), dtype=bool)
    mask[np.flatnonzero(ok)[np.asarray(inl)]] = True
    return mask.reshape(depth.shape)


# the RANSAC seed too: with the 100 hypotheses of Open3D's default the NYU frame's floor plane came out
# 1-7 cm off and a patch of floor "stood" on it; the pipeline's 500 gave the same plane for seeds 0-2
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("name", ["pcl", "tum", "nyu"])
def test_a_real_frame_gives_a_plausible_target_or_none_never_the_floor(name, seed, tmp_path):
    seq = real_frames(name, tmp_path)
    depth = seq.metric_depth(torch.float32)[:, 0]  # (1,1,H,W) m
    stage = _stage()
    stage.tabletop.seed = seed
    est = stage(seq.rgb[:, 0], depth, seq.camera)
    res = est.candidates
    assert res is not None and res.status.shape == (1,)
    floor = torch.from_numpy(_open3d_plane(depth[0, 0], seq.camera))
    mask = est.mask[0, 0]
    # clusters above the plane, none of them plausible: the target is implausible (a status, not a target)
    assert bool(est.implausible[0]) == (int(res.status[0]) == int(TabletopStatus.NO_PLAUSIBLE))
    if int(res.status[0]) != int(TabletopStatus.FOUND):
        assert not est.found[0] and not mask.any() and not est.ok[0]  # "none" is a status, with an empty mask
        return
    k = int(res.target[0])
    assert bool(res.plausible[0, k]) and est.found[0]
    area = int(mask.sum())
    assert 0 < area < 0.1 * mask.numel()  # an object, not a surface filling the view
    # most of it is off the dominant plane: a low object 2-3 m away (TUM's is a red one on the floor, 6 cm
    # tall) has its lower part within Open3D's 1 cm band of a plane whose depth noise is about as large
    assert int((mask & floor).sum()) < 0.5 * area
    assert 0.02 <= float(res.height[0, k]) <= 0.35  # it stands up from the plane
    assert torch.isfinite(est.centroid[0]).all() if est.ok[0] else True


def test_the_pcl_cloud_target_is_one_of_its_objects(tmp_path):
    seq = real_frames("pcl", tmp_path)
    depth = seq.metric_depth(torch.float32)[:, 0]
    est = _stage()(seq.rgb[:, 0], depth, seq.camera)
    res = est.candidates
    assert int(res.status[0]) == int(TabletopStatus.FOUND)
    # the carton and the two whole bottles are the three largest plausible candidates (tests/geometry
    # checks their centroids against Open3D's plane + DBSCAN); the target is one of them
    plausible = res.plausible[0] & res.valid[0]
    assert int(plausible.sum()) >= 3
    big = torch.argsort(torch.where(plausible, res.pixels[0], -1), descending=True)[:3]
    assert int(res.target[0]) in big.tolist()
    assert est.ok[0] and 0.5 < float(est.centroid[0, 2]) < 2.1  # a centroid inside the cloud's depth range


def test_the_rgbd_recognizer_names_the_carton_a_box(tmp_path):
    """PCL's cloud: the three largest plausible clusters (the "all" jug, the milk carton, the Clorox bottle,
    left to right) through the shipped RGB-D recognizer, with the plane found on the carpet: the carton is a
    box. (The jug and the bottle are none of the three primitives; their names are not checked.)"""
    from dkpos.recognition import load_rgbd_classifier
    from dkpos.types import TARGET_CLASSES

    seq = real_frames("pcl", tmp_path)
    depth = seq.metric_depth(torch.float32)[:, 0]
    est = _stage()(seq.rgb[:, 0], depth, seq.camera)
    res = est.candidates
    plausible = res.plausible[0] & res.valid[0]
    big = torch.argsort(torch.where(plausible, res.pixels[0], -1), descending=True)[:3]
    order = big[torch.argsort(res.centroid[0, big, 0])]  # left to right in the camera's x
    masks = res.masks()[0, order][:, None]  # (3,1,H,W)
    cloud = backproject(depth.double(), seq.camera).expand(3, -1, -1, -1)
    plane = res.plane[0].double()
    clf = load_rgbd_classifier()
    d = clf.classify_target(masks, cloud, plane[:3].expand(3, 3), (-plane[3]).expand(3))
    names = [TARGET_CLASSES[i] if i >= 0 else None for i in d.label.tolist()]
    assert names[1] == "box", names
    # and the pipeline's rgbd path names its target by the same recognizer
    k = int(res.target[0])
    j = order.tolist().index(k) if k in order.tolist() else None
    if j is not None:
        assert int(est.label[0]) == int(d.label[j])


def test_the_candidates_figure_names_every_candidate_and_why_it_was_left_out(tmp_path):
    from matplotlib.colors import to_rgb

    from dkpos.viz.pipeline import plot_target_candidates

    seq = real_frames("pcl", tmp_path)
    est = _stage()(seq.rgb[:, 0], seq.metric_depth(torch.float32)[:, 0], seq.camera)
    res = est.candidates
    fig = plot_target_candidates(seq.rgb[0, 0], est, 0, title="pcl")
    ax = fig.axes[0]
    texts = {t.get_text().split(":")[0]: t for t in ax.texts}
    valid = res.valid[0].nonzero().flatten().tolist()
    assert sorted(int(k) for k in texts) == valid  # one label per candidate, numbered by its slot
    chosen = int(res.target[0])
    assert np.allclose(to_rgb(texts[str(chosen)].get_bbox_patch().get_facecolor()), (0.1, 0.85, 0.2))
    for k in valid:
        text = texts[str(k)].get_text()
        assert text.endswith(")") != bool(res.plausible[0, k])  # the implausible ones say why
    assert "target = candidate" in ax.get_title() and "pcl" in ax.get_title()
    fig.savefig(tmp_path / "c.png")
    assert (tmp_path / "c.png").stat().st_size > 10_000


def test_a_cluster_pixel_whose_median_depth_jumps_to_the_background_leaves_the_target_cloud():
    """The RGB-D cluster is judged on the first frame; the cloud is the median over K frames. A silhouette pixel
    that read the target in the first frame and the background after would land 30 cm behind the target (it
    pulled a box's fitted footprint 6 cm long in one simulated scene): it is left out by the clustering's own
    depth-jump rule, and the surface centroid is the plate's (closed form: the plate's pixels back-projected)."""
    from dkpos.geometry.camera import KinectV1
    from dkpos.pipeline.target import TargetLocalisation

    cam = KinectV1()
    K, H, W = 5, cam.height, cam.width
    depth = torch.full((1, K, H, W), 1.3)
    plate = torch.zeros(H, W, dtype=torch.bool)
    plate[200:260, 300:340] = True
    depth[0, :, plate] = 1.0
    ring = torch.zeros(H, W, dtype=torch.bool)
    ring[197:263, 297:343] = True
    ring &= ~plate
    depth[0, 0, ring] = 1.0  # read the target once, the background in the other four frames
    mask = (plate | ring)[None, None]
    cfg = replace(PipelineConfig().target, segmentation="rgbd", centroid="surface", mask_erode_px=1)
    loc = TargetLocalisation(cfg)(mask, depth, cam, torch.tensor([1]), None)
    # the 1 px the stage drops at the rim is the ring's; the cloud is exactly the plate's pixels (in raster
    # order); the centroid of the half the simplification keeps lies within a millimetre of theirs
    expected = backproject(depth[:, :1].double(), cam)[0][plate]
    assert int(loc["valid"].sum()) == int(plate.sum())
    torch.testing.assert_close(loc["points"][0][loc["valid"][0]].double(), expected, rtol=0, atol=1e-6)
    assert float((loc["surface"][0].double() - expected.mean(0)).norm()) < 1e-3
