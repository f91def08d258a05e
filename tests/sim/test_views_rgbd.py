"""The RGB-D target views (one object on a table, anywhere in the Kinect's frame): geometry against closed forms."""

import math
from dataclasses import replace

import pytest
import torch

from dkpos.config import ConfigError
from dkpos.geometry.camera import KinectV1, depth_step
from dkpos.sim import Instance, SensorModel
from dkpos.sim.views import RGBDTargetDataset, RGBDViewConfig, iter_rgbd_views, render_rgbd_views, sample_rgbd_views

CAM = KinectV1()


@pytest.fixture(scope="module")
def params():
    return sample_rgbd_views(60, seed=21)


def _ideal(p, idx):
    return render_rgbd_views(p, idx, int(p["window"][idx].max()), 21, CAM, SensorModel.ideal())


def test_sampling_is_reproducible_and_covers_the_ranges(params):
    again = sample_rgbd_views(60, seed=21)
    assert all(torch.equal(params[k], again[k]) for k in params)
    other = sample_rgbd_views(60, seed=22)
    assert not torch.equal(params["size"], other["size"])
    p = sample_rgbd_views(600, seed=3)
    assert set(p["label"].tolist()) == {0, 1, 2}
    dist = (p["eye"] - torch.stack([torch.zeros(600), torch.zeros(600), p["size"][:, 2] / 2], -1).double()).norm(dim=-1)
    assert 0.6 <= float(dist.min()) and float(dist.max()) <= 2.5 and float(dist.max() - dist.min()) > 1.5
    # positions across the whole frame, not only its centre
    assert float(p["pixel"][:, 0].min()) < 100 and float(p["pixel"][:, 0].max()) > 540
    assert float(p["pixel"][:, 1].min()) < 80 and float(p["pixel"][:, 1].max()) > 400
    # the camera axes are a rotation
    R = p["R_obj_cam"]
    torch.testing.assert_close(R.transpose(1, 2) @ R, torch.eye(3, dtype=R.dtype).expand_as(R))
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(600, dtype=R.dtype))
    assert bool(((p["label"] == 0) & (p["kind"] == 1)).any()) and bool(((p["label"] == 1) & (p["kind"] == 1)).any())


def test_config_checks_its_ranges():
    with pytest.raises(ConfigError, match="distance_m"):
        RGBDViewConfig(distance_m=(2.0, 1.0))
    with pytest.raises(ConfigError, match="occluder_prob"):
        RGBDViewConfig(occluder_prob=1.5)


def test_the_object_is_seen_where_it_was_placed(params):
    # its centre, moved into the camera frame, projects onto the pixel drawn for it
    centre = torch.stack([torch.zeros(60), torch.zeros(60), params["size"][:, 2] / 2], -1).double()
    p_cam = ((centre - params["eye"])[:, None] @ params["R_obj_cam"])[:, 0]
    uv = torch.stack([CAM.fx * p_cam[:, 0] / p_cam[:, 2] + CAM.cx, CAM.fy * p_cam[:, 1] / p_cam[:, 2] + CAM.cy], -1)
    torch.testing.assert_close(uv, params["pixel"])


def test_a_ball_and_the_table_are_where_the_closed_forms_say(params):
    balls = (params["label"] == 2).nonzero().flatten()[:6]
    out = _ideal(params, balls)
    r = params["size"][balls, 0] / 2
    centre_obj = torch.stack([torch.zeros_like(r), torch.zeros_like(r), r], -1)
    c_cam = ((centre_obj - params["eye"][balls])[:, None] @ params["R_obj_cam"][balls])[:, 0]
    inst = out["ground_truth"]["instance"][:, 0]
    for k in range(len(balls)):
        on_ball = inst[k] == int(Instance.TARGET)
        p = out["cloud"][k][on_ball & torch.isfinite(out["cloud"][k]).all(-1)].double()
        step = float(depth_step(torch.tensor(float(c_cam[k, 2])), CAM.depth))  # only the 11-bit quantisation
        dev = (p - c_cam[k]).norm(dim=-1) - r[k]
        assert float(dev.abs().max()) < step and p.shape[0] > 50
        # the table: every table point is on the plane up . p = support
        tab = out["cloud"][k][(inst[k] == int(Instance.TABLE)) & torch.isfinite(out["cloud"][k]).all(-1)].double()
        h = tab @ out["up_true"][k] - out["support_true"][k]
        assert float(h.abs().max()) < 1.5 * float(tab[:, 2].max()) ** 2 * 0.0031  # a raw step at that depth
        # the ball rests on the table: its centre is one radius above the plane
        assert float(c_cam[k] @ out["up_true"][k] - out["support_true"][k]) == pytest.approx(float(r[k]), abs=1e-9)


def test_the_cluster_is_the_targets_visible_pixels_with_a_reading(params):
    small = torch.argsort(params["window"])[:30]  # the 30 smallest windows: one batch, quick
    out = render_rgbd_views(params, small, int(params["window"][small].max()), 21, CAM)
    inst = out["ground_truth"]["instance"]
    m = out["mask"]
    assert not bool((m & (inst != int(Instance.TARGET))).any())
    assert not bool((m[:, 0] & ~torch.isfinite(out["cloud"]).all(-1)).any())
    # above the bottom cut: every cluster point is at least its cut above the true table plane
    h = (out["cloud"].double() * out["up_true"][:, None, None]).sum(-1) - out["support_true"][:, None, None]
    assert bool((h[m[:, 0]] > 0).all())
    # the occluder hides at most max_occluded of the silhouette, and is labelled as the arm
    assert float(out["occluded"].max()) <= RGBDViewConfig().max_occluded + 1e-9
    assert bool((out["occluded"] > 0.05).any()) and bool((inst == int(Instance.ARM)).any())
    # the plane handed over: unit normal, within a few degrees of the true one
    cos = (out["up"] * out["up_true"]).sum(-1)
    torch.testing.assert_close(out["up"].norm(dim=-1), torch.ones(30, dtype=torch.float64))
    assert float(cos.min()) > math.cos(math.radians(5))


def test_a_view_renders_the_same_alone_and_in_any_batch(params):
    ds = RGBDTargetDataset(60, seed=21)
    idx = torch.tensor([4, 9, 30])
    big = render_rgbd_views(params, idx, int(params["window"][idx].max()) + 12, 21, CAM)
    S = big["mask"].shape[-1]
    for k, i in enumerate(idx.tolist()):
        one = ds[i]
        w = int(params["window"][i])
        o = S // 2 - w // 2
        m = big["mask"][k, 0, o : o + w, o : o + w]
        assert torch.equal(m, one["mask"][0]) and int(m.sum()) > 20
        torch.testing.assert_close(big["cloud"][k, o : o + w, o : o + w][m], one["cloud"][m], rtol=0, atol=0)
        assert one["image"].shape == (3, w, w) and one["label"] == params["label"][i]
        assert torch.equal(big["origin"][k] + o, one["origin"])


def test_iteration_covers_every_view_once_sorted_by_window():
    seen, sides = [], []
    far = replace(RGBDViewConfig(), distance_m=(1.8, 2.5))  # small windows: quick
    for batch in iter_rgbd_views(25, seed=5, config=far, batch_size=8, sensor=SensorModel.ideal()):
        seen += batch["index"].tolist()
        sides.append(batch["mask"].shape[-1])
        assert batch["cloud"].shape[1:3] == batch["mask"].shape[-2:]
    assert sorted(seen) == list(range(25)) and sides == sorted(sides)
    with pytest.raises(ValueError, match="batch_size"):
        next(iter_rgbd_views(5, batch_size=0))


def test_bottles_have_a_neck_and_cartons_are_tall():
    cfg = replace(RGBDViewConfig(), bottle_fraction=1.0, carton_fraction=1.0, occluder_prob=0.0)
    p = sample_rgbd_views(40, seed=8, config=cfg)
    bottles = ((p["label"] == 0) & (p["kind"] == 1)).nonzero().flatten()[:4]
    out = render_rgbd_views(p, bottles, int(p["window"][bottles].max()), 8, CAM, SensorModel.ideal())
    for k, i in enumerate(bottles.tolist()):
        pts = out["cloud"][k][out["ground_truth"]["instance"][k, 0] == int(Instance.TARGET)].double()
        pts = pts[torch.isfinite(pts).all(-1)]
        up = out["up_true"][k]
        h = pts @ up - out["support_true"][k]
        base = (-p["eye"][i]) @ p["R_obj_cam"][i]  # the object frame's origin (on the table) in the camera frame
        rel = pts - base
        radial = (rel - (rel @ up)[:, None] * up).norm(dim=-1)
        step = float(depth_step(pts[:, 2].max(), CAM.depth))
        r, neck = float(p["size"][i, 0] / 2), float(p["neck_r"][i])
        cap = float(p["shoulder_r"][i] - (p["shoulder_r"][i] ** 2 - r**2).sqrt())
        # the body is the bottle's radius from the axis, the neck (above the shoulder) the neck's radius
        body = h < float(p["body_h"][i]) - 0.005
        assert float((radial[body] - r).abs().max()) < step
        above = h > float(p["body_h"][i]) + cap + 0.003
        assert int(above.sum()) > 3 and float(radial[above].max()) < neck + step
        assert float(h.max()) <= float(p["size"][i, 2]) + step
    cartons = (p["label"] == 1) & (p["kind"] == 1)
    assert bool((p["size"][cartons, 2] >= 0.15).all()) and bool((p["size"][cartons, 0] <= 0.1).all())


def test_an_occluders_projector_shadow_counts_against_max_occluded():
    # views 832 and 139 of seed 3000: a capsule near the camera, beside the line of sight (it hides nothing in
    # colour), whose projector shadow, f b (1/z_occ - 1/z_obj) ~ 30 px wide, falls on the whole of a small far ball
    p = sample_rgbd_views(2000, seed=3000)
    idx = torch.tensor([832, 139])
    assert bool(p["occluder"][idx].all()) and bool((p["label"][idx] == 2).all())
    bare = {**p, "occluder": torch.zeros_like(p["occluder"])}
    side = int(p["window"][idx].max())
    out = render_rgbd_views(p, idx, side, 3000, CAM)
    free = render_rgbd_views(bare, idx, side, 3000, CAM)
    n_out, n_free = out["mask"].sum((1, 2, 3)), free["mask"].sum((1, 2, 3))
    assert bool((n_free > 100).all())
    # the occluder may take the depth of at most max_occluded of the object (here it is left out)
    assert bool((n_out >= (1 - RGBDViewConfig().max_occluded) * n_free).all())
    assert float(out["occluded"].max()) <= RGBDViewConfig().max_occluded + 1e-9
    # with the shadow off the occluder is kept (it hides nothing), and takes nothing
    flat = render_rgbd_views(p, idx, side, 3000, CAM, replace(SensorModel(), projector_shadow=False))
    assert bool((flat["ground_truth"]["instance"] == int(Instance.ARM)).any())
