"""The positioning chains' image functions (dkpos.vision.target) and the soft pieces they are built of.

``segment_target`` (the hard target region), ``soft_target_weights`` (its soft form), ``color_mask`` (the
gripper marker), ``preprocess_gray``, ``batch_box``; the soft threshold with tensor level and temperature
(``threshold``), ``soft_component_weights`` and ``component_touching``.
"""

import colorsys
from dataclasses import replace

import cv2
import numpy as np
import pytest
import scipy.ndimage
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.pipeline.config import PipelineConfig
from dkpos.vision import (
    SegmentConfig,
    TargetSegmenter,
    batch_box,
    color_mask,
    component_touching,
    connected_components,
    dilate,
    median_blur,
    preprocess_gray,
    segment_target,
    soft_component_weights,
    soft_target_weights,
    threshold,
    to_gray,
)
from dkpos.vision.modules import target_region


def _scene(seed=0, B=2, H=48, W=64):
    """Bright textured background, one large dark object (larger in each image) and a smaller dark blob (uint8 RGB)."""
    g = np.random.default_rng(seed)
    img = np.clip(g.normal(150, 6, size=(B, H, W, 3)), 0, 255)
    for b in range(B):
        y0, x0, h, w = 4 + b, 6 + 2 * b, H // 3 + 2 * b, W // 4 + 2 * b
        img[b, y0 : y0 + h, x0 : x0 + w] = g.normal([30, 40, 90], 3, size=(h, w, 3))  # the target
        img[b, H - 10 : H - 4, W - 12 : W - 6] = g.normal([35, 35, 60], 3, size=(6, 6, 3))  # a smaller dark thing
    return torch.from_numpy(img.astype(np.uint8)).permute(0, 3, 1, 2).contiguous()


def _plain(cfg: SegmentConfig) -> SegmentConfig:
    """The pipeline's segmentation without the rim reclaim and the minimum area."""
    return replace(cfg, reclaim_edges=0, min_area_px=0)


SEGMENT = PipelineConfig().vision.segment  # fixed 68, the dark side, full-weight edges, reclaim 40, area 40


# --------------------------------------------------------------------------- color_mask


def test_color_mask_matches_opencv_hsv(rng):
    img = rng.integers(0, 256, size=(2, 24, 32, 3), dtype=np.uint8)
    ours = color_mask(torch.from_numpy(img).permute(0, 3, 1, 2), 25.0, 18.0, 0.5, 0.4)[:, 0].numpy()
    for b in range(2):
        hsv = cv2.cvtColor(img[b], cv2.COLOR_RGB2HSV_FULL).astype(float)  # H in [0,255] for 360 deg
        rgbf = img[b].astype(float) / 255
        mx, mn = rgbf.max(-1), rgbf.min(-1)
        sat = np.where(mx > 0, (mx - mn) / np.maximum(mx, 1e-12), 0)
        hue = hsv[..., 0] * 360 / 256
        dh = (hue - 25 + 180) % 360 - 180
        ref = (np.abs(dh) <= 18) & (sat >= 0.5) & (mx >= 0.4) & (mx > mn)
        # OpenCV quantises hue to 256 levels: agree away from the tolerance edge
        edge = np.abs(np.abs(dh) - 18) < 2.0
        np.testing.assert_array_equal(ours[b][~edge], ref[~edge])


@pytest.mark.parametrize("sat,val", [(0.55, 0.45), (0.0, 0.0), (0.8, 0.1), (0.3, 0.9)])
@pytest.mark.parametrize("hue,tol", [(25.0, 18.0), (350.0, 20.0)])  # the second band wraps through 0
def test_color_mask_prefilter_is_exact(rng, sat, val, hue, tol):
    """The sparse path equals the plain HSV cone test (float HSV, as colorsys defines it) on every pixel."""
    img = rng.integers(0, 256, size=(3, 20, 30, 3), dtype=np.uint8)
    img[0, :5] = [200, 120, 40]  # some orange
    img[1, :5] = [220, 30, 60]  # some crimson
    ours = color_mask(torch.from_numpy(img).permute(0, 3, 1, 2), hue, tol, sat, val)[:, 0].numpy()
    flat = img.reshape(-1, 3) / 255.0
    hsv = np.array([colorsys.rgb_to_hsv(*p) for p in flat])
    h = hsv[:, 0] * 360
    dh = (h - hue + 180) % 360 - 180
    ref = (np.abs(dh) <= tol) & (hsv[:, 1] >= sat) & (hsv[:, 2] >= val) & (hsv[:, 1] > 0)
    # float round-off at the exact tolerance edges only
    edge = (np.abs(np.abs(dh) - tol) < 1e-6) | (np.abs(hsv[:, 1] - sat) < 1e-6) | (np.abs(hsv[:, 2] - val) < 1e-6)
    np.testing.assert_array_equal(ours.reshape(-1)[~edge], ref[~edge])
    assert ours.reshape(-1)[~edge].any()


def test_color_mask_of_float_rgb_is_that_of_its_uint8(rng):
    img = torch.from_numpy(rng.integers(0, 256, size=(2, 3, 16, 20), dtype=np.uint8))
    img[0, :, :4] = torch.tensor([200, 120, 40], dtype=torch.uint8)[:, None, None]
    ref = color_mask(img, 25.0, 18.0, 0.55, 0.45)
    assert ref.dtype == torch.bool and ref.shape == (2, 1, 16, 20) and bool(ref.any())
    assert torch.equal(color_mask(img.double() / 255, 25.0, 18.0, 0.55, 0.45), ref)


def test_color_mask_rejects_bad_input():
    with pytest.raises(ValueError, match="rgb"):
        color_mask(torch.zeros(1, 1, 4, 4, dtype=torch.uint8), 25.0, 18.0, 0.5, 0.4)
    with pytest.raises(ValueError, match="hue_tolerance_deg"):
        color_mask(torch.zeros(1, 3, 4, 4, dtype=torch.uint8), 25.0, 180.0, 0.5, 0.4)


# --------------------------------------------------------------------------- preprocess_gray


@pytest.mark.parametrize("ksize", [1, 3, 5])
def test_preprocess_gray_is_gray_then_median(rng, ksize):
    rgb = torch.from_numpy(rng.integers(0, 256, size=(2, 3, 17, 23), dtype=np.uint8))
    gray = preprocess_gray(rgb, ksize)
    ref = to_gray(rgb) if ksize == 1 else median_blur(to_gray(rgb), ksize)
    assert gray.dtype == torch.uint8 and torch.equal(gray, ref)
    for b in range(2):  # and OpenCV's
        cv = cv2.cvtColor(rgb[b].permute(1, 2, 0).numpy(), cv2.COLOR_RGB2GRAY)
        if ksize > 1:
            cv = cv2.medianBlur(cv, ksize)
        np.testing.assert_array_equal(gray[b, 0].numpy(), cv)
    # float [0,1] frames are quantised to their uint8 first: the same gray
    assert torch.equal(preprocess_gray(rgb.float() / 255, ksize), gray)


# --------------------------------------------------------------------------- segment_target


def test_segment_target_without_reclaim_or_area_is_the_target_segmenter():
    rgb = _scene()
    for cfg in (_plain(SEGMENT), _plain(SegmentConfig()), _plain(replace(SEGMENT, threshold="otsu"))):
        mask, found, gray = segment_target(rgb, cfg)
        ref = TargetSegmenter(cfg)(rgb)
        assert mask.dtype == torch.bool and torch.equal(mask, ref)
        assert torch.equal(gray, preprocess_gray(rgb, cfg.median_ksize))
        assert found.shape == (2,) and bool(found.all())  # min_area_px = 0: every region counts
    mask, _, _ = segment_target(rgb, _plain(SEGMENT))
    assert (mask.flatten(1).sum(1) > 200).all()  # the dark target was found, not the small blob


def test_segment_target_reclaims_the_rim_within_the_reclaim_levels():
    rgb = _scene()
    plain, _, gray = segment_target(rgb, _plain(SEGMENT))
    for reclaim in (10, 40):
        cfg = replace(SEGMENT, reclaim_edges=reclaim, min_area_px=0)
        mask, found, _ = segment_target(rgb, cfg)
        # exactly the region plus its 8-neighbours darker than threshold + reclaim
        near = gray.float() < cfg.fixed_threshold + reclaim
        assert torch.equal(mask, plain | (dilate(plain, 3) & near))
        assert bool(found.all())
    # a bright target (invert=False): the neighbours brighter than threshold - reclaim rejoin
    bright = replace(SEGMENT, invert=False, fixed_threshold=120.0, min_area_px=0)
    plain_b, _, _ = segment_target(255 - rgb, replace(bright, reclaim_edges=0))
    mask_b, _, gray_b = segment_target(255 - rgb, replace(bright, reclaim_edges=30))
    assert torch.equal(mask_b, plain_b | (dilate(plain_b, 3) & (gray_b.float() > 120.0 - 30)))
    # no reclaim for a threshold that is not fixed
    otsu = replace(SEGMENT, threshold="otsu", reclaim_edges=40, min_area_px=0)
    assert torch.equal(segment_target(rgb, otsu)[0], TargetSegmenter(otsu)(rgb))


def test_segment_target_drops_a_region_below_the_minimum_area():
    rgb = _scene()
    mask, _, _ = segment_target(rgb, _plain(SEGMENT))
    area = mask.flatten(1).sum(1)
    cut = int(area[0]) + 1  # image 0 falls short, image 1 (a larger region) does not
    assert int(area[1]) >= cut
    small, found, _ = segment_target(rgb, replace(SEGMENT, reclaim_edges=0, min_area_px=cut))
    assert found.tolist() == [False, True]
    assert not bool(small[0].any())  # not found: an empty mask
    assert torch.equal(small[1], mask[1])


def test_segment_target_finds_nothing_in_a_blank_frame():
    blank = torch.full((1, 3, 24, 32), 200, dtype=torch.uint8)
    mask, found, _ = segment_target(blank, SEGMENT)
    assert not bool(mask.any()) and found.tolist() == [False]


# --------------------------------------------------------------------------- soft_target_weights


def test_soft_target_weights_tend_to_the_hard_region():
    rgb = _scene()
    # a level between integers: the fused image is integer, so the hard test and the sigmoid agree exactly
    cfg = _plain(replace(SEGMENT, fixed_threshold=68.5))
    hard = target_region(rgb, cfg)
    assert bool(hard.any())
    errs = []
    for tau in (20.0, 1e-2, 1e-4):
        w, labels = soft_target_weights(
            rgb, cfg, torch.tensor(68.5, dtype=torch.float64), torch.tensor(tau, dtype=torch.float64), 1e-4, 0.0
        )
        assert w.dtype == torch.float32 and w.shape == (2, 1, 48, 64) and labels.dtype == torch.int64
        assert float(w.min()) >= 0.0 and float(w.max()) <= 1.0
        errs.append(float((w - hard.float()).abs().max()))
    assert errs[0] > errs[-1]
    assert errs[-1] < 1e-6
    np.testing.assert_array_equal((w > 0.5).numpy(), hard.numpy())
    # the candidates are the components of the hard thresholded image (margin 0)
    assert torch.equal(labels > 0, ~threshold(target_front_end_fused(rgb, cfg), 68.5))


def target_front_end_fused(rgb, cfg):
    from dkpos.vision.modules import target_front_end

    return target_front_end(rgb, cfg, None)[1]


def test_soft_target_weights_are_the_soft_step_times_the_soft_choice():
    rgb = _scene()
    cfg = _plain(SEGMENT)
    level, tau = torch.tensor(70.3, dtype=torch.float64), torch.tensor(3.0, dtype=torch.float64)
    w, labels = soft_target_weights(rgb, cfg, level, tau, 0.5, candidate_margin=2.0)
    fused = target_front_end_fused(rgb, cfg).float()
    soft = 1.0 - torch.sigmoid((fused - 70.3) / 3.0)
    assert torch.equal(labels, connected_components(fused <= 70.3 + 2.0 * 3.0))
    torch.testing.assert_close(w, soft * soft_component_weights(labels, soft, 0.5), rtol=1e-5, atol=1e-6)
    assert float(w[labels == 0].abs().max()) == 0.0  # outside the candidates: no weight


def test_soft_target_weights_gradcheck_in_level_and_temperature():
    rgb = _scene(B=1, H=32, W=40)
    cfg = _plain(SEGMENT)
    # level + margin * temperature (68.3 + 2 * 4.1 = 76.5) between integers: a small step changes no candidate
    level = torch.tensor(68.3, dtype=torch.float64, requires_grad=True)
    tau = torch.tensor(4.1, dtype=torch.float64, requires_grad=True)

    def f(lv, t):
        return soft_target_weights(rgb, cfg, lv, t, 0.4, 2.0)[0].double()

    # the fused image and the soft step are float32 (the image's units): a float32-sized step and tolerance
    assert torch.autograd.gradcheck(f, (level, tau), eps=1e-2, atol=2e-4, rtol=2e-3)
    w = f(level, tau)
    (w * torch.rand_like(w)).sum().backward()
    assert float(level.grad.abs()) > 0 and float(tau.grad.abs()) > 0


def test_soft_target_weights_reject_a_threshold_that_is_not_fixed():
    with pytest.raises(ValueError, match="fixed"):
        soft_target_weights(_scene(), replace(SEGMENT, threshold="otsu"), torch.tensor(68.0), torch.tensor(1.0), 0.2)
    with pytest.raises(ValueError, match="rgb"):
        soft_target_weights(
            torch.zeros(1, 1, 8, 8, dtype=torch.uint8), SEGMENT, torch.tensor(68.0), torch.tensor(1.0), 0.2
        )


# --------------------------------------------------------------------------- the soft threshold with tensors


def test_soft_threshold_with_tensor_level_and_temperature_tends_to_the_step():
    x = torch.linspace(0, 255, 511, dtype=torch.float64).reshape(1, 1, 7, 73)
    level = torch.tensor(68.3, dtype=torch.float64)
    soft = 1.0 - threshold(x, level, temperature=torch.tensor(1e-3, dtype=torch.float64))  # the dark side
    assert soft.dtype == torch.float64
    np.testing.assert_array_equal(soft.numpy() > 0.5, x.numpy() < 68.3)
    far = (x - 68.3).abs() > 0.1
    np.testing.assert_allclose(soft[far].numpy(), (x[far] < 68.3).double().numpy(), atol=1e-12)
    # and the same values as float arguments
    torch.testing.assert_close(threshold(x, level, temperature=torch.tensor(7.0, dtype=torch.float64)),
                               threshold(x, 68.3, temperature=7.0), rtol=0, atol=0)  # fmt: skip


def test_soft_threshold_gradcheck_in_level_and_temperature():
    x = torch.rand(2, 1, 3, 4, dtype=torch.float64) * 100
    lv = torch.tensor(50.0, dtype=torch.float64, requires_grad=True)
    tau = torch.tensor(7.0, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: 1.0 - threshold(x, a, temperature=b), (lv, tau))


def test_soft_threshold_refuses_bad_temperatures():
    x = torch.rand(1, 1, 3, 4, dtype=torch.float64)
    for bad in (torch.tensor(0.0), torch.tensor(-1.0), torch.tensor(float("nan"))):
        with pytest.raises(ValueError, match="temperature"):
            threshold(x, 0.5, temperature=bad)
    for bad in (torch.tensor([1.0, 2.0]), torch.tensor(1)):
        with pytest.raises(TypeError, match="temperature"):
            threshold(x, 0.5, temperature=bad)


# --------------------------------------------------------------------------- soft_component_weights


def test_soft_component_weights_tend_to_the_largest_component(rng):
    mask = rng.random((3, 1, 20, 24)) > 0.55
    labels = np.stack([scipy.ndimage.label(m[0], structure=np.ones((3, 3)))[0] for m in mask])[:, None]
    soft = torch.from_numpy(mask.astype(np.float64))
    w = soft_component_weights(torch.from_numpy(labels).long(), soft, temperature=1e-3).numpy()
    for b in range(3):
        areas = np.bincount(labels[b].ravel())[1:]
        best = np.argmax(areas) + 1
        if np.sort(areas)[-2] < areas.max():  # a unique largest component
            np.testing.assert_allclose(w[b], (labels[b] == best).astype(float), atol=1e-9)


def test_soft_component_weights_gradcheck_and_empty():
    labels = torch.tensor([[[[1, 1, 0, 2], [0, 0, 0, 2], [3, 0, 0, 2]]]])
    soft = torch.rand(1, 1, 3, 4, dtype=torch.float64).clamp_min(0.05).requires_grad_()
    assert torch.autograd.gradcheck(lambda s: soft_component_weights(labels, s, 0.5), (soft,))
    empty = soft_component_weights(torch.zeros(2, 1, 3, 4, dtype=torch.long), torch.rand(2, 1, 3, 4), 0.1)
    assert float(empty.abs().sum()) == 0.0


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.05, 3.0))
def test_soft_component_weights_are_a_distribution(seed, t):
    g = np.random.default_rng(seed)
    mask = g.random((1, 1, 9, 11)) > 0.5
    labels = scipy.ndimage.label(mask[0, 0], structure=np.ones((3, 3)))[0][None, None]
    soft = torch.from_numpy(g.random((1, 1, 9, 11)) * mask)
    w = soft_component_weights(torch.from_numpy(labels).long(), soft, t)
    per = [float(w[0, 0][torch.from_numpy(labels[0, 0] == k)][0]) for k in range(1, labels.max() + 1)]
    assert all(0 <= p <= 1 for p in per)
    if per:
        assert abs(sum(per) - 1) < 1e-9
    assert float(w[0, 0][torch.from_numpy(labels[0, 0] == 0)].abs().sum()) == 0.0


def test_soft_component_weights_rejects_bad_input():
    with pytest.raises(ValueError, match="labels"):
        soft_component_weights(torch.zeros(3, 4, dtype=torch.long), torch.zeros(3, 4), 0.1)
    with pytest.raises(ValueError, match="temperature"):
        soft_component_weights(torch.zeros(1, 1, 3, 4, dtype=torch.long), torch.zeros(1, 1, 3, 4), 0.0)


# --------------------------------------------------------------------------- component_touching


def _touching_reference(labels: np.ndarray, touch: np.ndarray) -> np.ndarray:
    out = np.zeros_like(touch)
    for b in range(labels.shape[0]):
        lab = labels[b, 0]
        hit = sorted(set(np.unique(lab[touch[b, 0]]).tolist()) - {0})
        if hit:
            areas = [(lab == k).sum() for k in hit]
            best = hit[int(np.argmax(areas))]  # the first (lowest label) on ties
            out[b, 0] = lab == best
    return out


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.2, 0.7), st.floats(0.0, 0.2))
def test_component_touching_is_the_largest_component_the_touch_meets(seed, p, q):
    g = np.random.default_rng(seed)
    mask = g.random((3, 1, 10, 13)) < p
    touch = g.random((3, 1, 10, 13)) < q
    labels = connected_components(torch.from_numpy(mask))
    ours = component_touching(labels, torch.from_numpy(touch))
    assert ours.dtype == torch.bool
    np.testing.assert_array_equal(ours.numpy(), _touching_reference(labels.numpy(), touch))


def test_component_touching_ignores_touches_on_the_background():
    labels = torch.tensor([[[[1, 1, 0, 2, 2, 2]]], [[[0, 0, 0, 0, 0, 0]]]])
    touch = torch.tensor([[[[False, False, True, False, False, False]]], [[[True] * 6]]])
    assert not bool(component_touching(labels, touch).any())
    touch[0, 0, 0, 0] = True  # touches the smaller component only
    assert component_touching(labels, touch)[0, 0, 0].tolist() == [True, True, False, False, False, False]


# --------------------------------------------------------------------------- batch_box


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(0, 6), st.floats(0.0, 0.05))
def test_batch_box_holds_every_set_pixel_grown_by_the_margin(seed, margin, p):
    g = np.random.default_rng(seed)
    mask = torch.from_numpy(g.random((3, 1, 12, 17)) < p)
    box = batch_box(mask, margin)
    if not bool(mask.any()):
        assert box is None
        return
    ys, xs = np.nonzero(mask.numpy().any(axis=(0, 1)))
    ref = (
        max(ys.min() - margin, 0),
        min(ys.max() + 1 + margin, 12),
        max(xs.min() - margin, 0),
        min(xs.max() + 1 + margin, 17),
    )
    assert box == tuple(int(v) for v in ref)
    y0, y1, x0, x1 = box
    assert int(mask[..., y0:y1, x0:x1].sum()) == int(mask.sum())
