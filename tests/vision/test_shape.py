import math

import cv2
import numpy as np
import pytest
import scipy.ndimage as ndi
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.vision import FEATURE_NAMES, largest_component, region_properties, shape_features

# A shape with the properties the paper states for its Figure 2 (8 x 9 pixels).
FIGURE2 = np.array(
    [
        [0, 0, 1, 0, 0, 0, 0, 0, 0],
        [0, 1, 1, 0, 0, 0, 0, 0, 0],
        [0, 1, 1, 1, 1, 1, 1, 1, 0],
        [1, 1, 1, 1, 1, 1, 1, 1, 1],
        [0, 1, 1, 1, 1, 1, 1, 1, 0],
        [0, 1, 1, 1, 1, 1, 1, 1, 0],
        [0, 1, 1, 1, 1, 1, 1, 1, 0],
        [0, 0, 1, 0, 0, 0, 0, 0, 0],
    ],
    dtype=bool,
)


def _opencv(region):
    cs, _ = cv2.findContours(region.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(cs, key=len)
    pts = c[:, 0, :].astype(np.float64)
    diam = np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(-1)).max()
    return len(c), cv2.arcLength(c, True), diam


def _check_against_opencv(masks):
    props = region_properties(torch.from_numpy(masks)[:, None])
    lc = largest_component(torch.from_numpy(masks)[:, None])[:, 0].numpy()
    for i, region in enumerate(lc):
        if not region.any():
            assert not props.valid[i] and props.features()[i].eq(0).all()
            continue
        n, per, diam = _opencv(region)
        assert props.contour_points[i].item() == n
        assert props.perimeter[i].item() == pytest.approx(per, rel=1e-6, abs=1e-5)  # float32 features
        assert props.area[i].item() == region.sum()
        assert props.longest_axis[i].item() == pytest.approx(diam, rel=1e-6, abs=1e-6)


def test_figure2():
    props = region_properties(torch.from_numpy(FIGURE2)[None, None])
    n, per, _ = _opencv(FIGURE2)
    assert n == 22 and props.contour_points.item() == 22
    assert props.diagonal_steps.item() == 8 and props.straight_steps.item() == 14
    perimeter = 14 + 8 * math.sqrt(2)
    assert props.perimeter.item() == pytest.approx(perimeter) and per == pytest.approx(perimeter)
    assert props.area.item() == 41
    assert props.longest_axis.item() == pytest.approx(8.0)
    assert props.axis_angle.item() == 0.0  # the paper's azimuth: "the azimuth is 0 in Figure 2"
    az = _azimuth_reference(FIGURE2, 0.0)
    assert props.azimuth.item() == pytest.approx(az, rel=1e-6)
    assert props.shape_coefficient.item() == pytest.approx(0.063984, abs=5e-7)
    # the boundary rectangle along the (horizontal) longest axis encloses the 9 x 8 pixel squares
    assert props.rect_length.item() == pytest.approx(9.0) and props.rect_width.item() == pytest.approx(8.0)
    feats, valid = shape_features(torch.from_numpy(FIGURE2)[None, None])
    assert valid.item() and feats.shape == (1, 7) and len(FEATURE_NAMES) == 7
    # float32 features, each at most ~3 float32 roundings (perimeter = s + sqrt(2) d, then area / perimeter^2)
    # away from the exact value
    rtol = 4 * np.finfo(np.float32).eps
    np.testing.assert_allclose(feats[0].numpy(), [22, perimeter, 41, 8, az, 8 / 9, 41 / perimeter**2], rtol=rtol)


def _azimuth_reference(region, longest_axis_angle):
    """Feature V from OpenCV's central moments (of the pixel centres; + 1/12 for the pixel squares) and the
    longest axis's angle: elongation times the angle between the longest axis and the principal axis."""
    m = cv2.moments(region.astype(np.uint8), binaryImage=True)
    a, d, c = m["mu20"] / m["m00"] + 1 / 12, m["mu02"] / m["m00"] + 1 / 12, m["mu11"] / m["m00"]
    lam1 = (a + d) / 2 + math.hypot((a - d) / 2, c)
    lam2 = (a + d) / 2 - math.hypot((a - d) / 2, c)
    theta = 0.5 * math.atan2(2 * c, a - d)
    rel = longest_axis_angle - theta
    rel -= math.pi * round(rel / math.pi)
    return (1 - math.sqrt(lam2 / lam1)) * abs(rel)


def test_random_blobs_match_opencv(rng):
    masks = rng.random((24, 15, 18)) < rng.random((24, 1, 1))
    masks[::3] = ndi.binary_dilation(masks[::3], structure=np.ones((1, 3, 3)))
    masks[5] = False
    _check_against_opencv(masks)


def test_thin_shapes_and_borders():
    shapes = []
    for build in (
        lambda m: m.__setitem__((3, slice(1, 12)), True),  # 1-px horizontal line
        lambda m: m.__setitem__((slice(0, 10), 0), True),  # 1-px vertical line on the border
        lambda m: np.fill_diagonal(m, True),  # diagonal line
        lambda m: m.__setitem__((slice(None), slice(None)), True),  # the full image
        lambda m: m.__setitem__((0, 0), True),  # a single corner pixel
        lambda m: m.__setitem__((slice(2, 9), slice(2, 9)), ndi.binary_dilation(np.eye(7, dtype=bool))),
    ):
        m = np.zeros((10, 13), bool)
        build(m)
        shapes.append(m)
    ring = np.zeros((10, 13), bool)
    ring[1:9, 2:11] = True
    ring[3:6, 4:8] = False  # a hole: only the outer boundary counts
    shapes.append(ring)
    diamond_hole = np.zeros((10, 13), bool)
    diamond_hole[2:7, 3:8] = True
    diamond_hole[4, 5] = False  # 4-isolated hole pixel
    shapes.append(diamond_hole)
    _check_against_opencv(np.stack(shapes))


def test_single_pixel_and_two_diagonal_pixels():
    m = torch.zeros(2, 1, 5, 5, dtype=torch.bool)
    m[0, 0, 2, 2] = True
    m[1, 0, 1, 1] = m[1, 0, 2, 2] = True
    p = region_properties(m)
    assert p.contour_points.tolist() == [1, 2]
    assert p.perimeter[0] == 0 and p.perimeter[1].item() == pytest.approx(2 * math.sqrt(2))
    assert p.shape_coefficient[0] == 0 and p.valid.all()
    assert p.axis_angle[1].item() == pytest.approx(math.pi / 4)  # v points down: a "\" diagonal is +45 degrees
    # the principal axis is that diagonal too: feature V is 0 (an axis along the longest axis)
    assert p.principal_angle[1].item() == pytest.approx(math.pi / 4) and p.azimuth[1].item() == pytest.approx(0.0)
    assert p.rectangle_flatness[0] == 1


def test_azimuth_and_rectangle_of_a_rotated_bar():
    m = np.zeros((1, 20, 20), bool)
    for t in range(12):  # 1-px bar at slope -1/2 (v down): angle atan2(-1, 2)
        m[0, 15 - t // 2, 2 + t] = True
    p = region_properties(torch.from_numpy(m)[:, None])
    assert p.longest_axis.item() == pytest.approx(math.hypot(11, 5))
    assert p.axis_angle.item() == pytest.approx(math.atan2(-5, 11))
    assert 0 < p.rectangle_flatness.item() < 0.3
    assert p.azimuth.item() == pytest.approx(_azimuth_reference(m[0], math.atan2(-5, 11)), rel=1e-5)


@pytest.mark.parametrize("length,width", [(20, 8), (31, 5), (12, 11), (40, 40), (9, 1)])
def test_azimuth_of_an_axis_aligned_rectangle_is_closed_form(length, width):
    # the moments of an l x w block of pixel squares are l^2/12 and w^2/12 (elongation 1 - w/l), and its longest
    # axis joins opposite corner pixel centres: atan((w-1)/(l-1)) from the long side
    m = torch.zeros(2, 1, 48, 48, dtype=torch.bool)
    m[0, 0, 3 : 3 + width, 2 : 2 + length] = True
    m[1, 0, 2 : 2 + length, 5 : 5 + width] = True  # the same block turned by 90 degrees
    p = region_properties(m)
    expected = (1 - width / length) * math.atan2(width - 1, length - 1)
    assert p.azimuth.tolist() == pytest.approx([expected, expected], abs=1e-6)
    assert p.elongation.tolist() == pytest.approx([1 - width / length] * 2, abs=1e-6)


def test_azimuth_of_discs_carries_no_weight():
    # a disc's longest axis is any of many near-equal diameters (the paper's angle jumps from one sub-pixel
    # offset to the next), but its elongation is pixel noise: feature V stays near 0
    r = torch.arange(80, dtype=torch.float64)
    v, u = torch.meshgrid(r, r, indexing="ij")
    offsets = torch.linspace(0, 1, 9, dtype=torch.float64)
    m = torch.stack([(u - 39.5 - o) ** 2 + (v - 39.1 - 0.7 * o) ** 2 <= 23.5**2 for o in offsets])[:, None]
    p = region_properties(m)
    assert p.axis_angle.max() - p.axis_angle.min() > 0.3  # the paper's angle is arbitrary
    assert float(p.azimuth.max()) < 0.01 and float(p.elongation.max()) < 0.02


def test_largest_component_is_measured():
    m = np.zeros((1, 12, 12), bool)
    m[0, 1:3, 1:3] = True
    m[0, 6:11, 5:11] = True
    p = region_properties(torch.from_numpy(m)[:, None])
    assert p.area.item() == 30 and p.box[0].tolist() == [6, 10, 5, 10]


def test_translation_and_rotation_invariance():
    m = np.zeros((1, 16, 16), bool)
    m[0, 3:8, 2:11] = True
    m[0, 8, 4] = True
    a = region_properties(torch.from_numpy(m)[:, None]).features()
    b = region_properties(torch.from_numpy(np.roll(m, (4, 3), (1, 2)))[:, None]).features()
    c = region_properties(torch.from_numpy(np.rot90(m, 2, (1, 2)).copy())[:, None]).features()
    torch.testing.assert_close(a, b)
    torch.testing.assert_close(a, c)


@settings(max_examples=40, deadline=None)
@given(h=st.integers(1, 10), w=st.integers(1, 10), p=st.floats(0.05, 1.0), seed=st.integers(0, 2**31))
def test_property_matches_opencv(h, w, p, seed):
    _check_against_opencv(np.random.default_rng(seed).random((2, h, w)) < p)


def test_float_mask_and_dtype():
    m = torch.zeros(1, 1, 6, 6, dtype=torch.float64)
    m[0, 0, 1:4, 1:5] = 0.9
    f, v = shape_features(m)
    assert f.dtype == torch.float64 and v.all() and f[0, 2] == 12


def test_errors():
    with pytest.raises(ValueError, match="mask"):
        shape_features(torch.zeros(2, 5, 5, dtype=torch.bool))
    with pytest.raises(TypeError, match="mask"):
        shape_features(torch.zeros(1, 1, 5, 5, dtype=torch.uint8))


def test_larger_smooth_blobs_with_holes_match_opencv(rng):
    field = ndi.gaussian_filter(rng.random((6, 60, 80)), (0, 3, 3))
    masks = field > np.quantile(field, 0.45, axis=(1, 2), keepdims=True)
    masks[:3] &= ~(field[:3] > np.quantile(field[:3], 0.8, axis=(1, 2), keepdims=True))  # carve holes
    _check_against_opencv(masks)


def test_batch_results_equal_per_image_results(rng):
    masks = rng.random((5, 1, 12, 14)) < 0.5
    masks[2] = False
    batched = region_properties(torch.from_numpy(masks)).features()
    for i in range(5):
        torch.testing.assert_close(batched[i], region_properties(torch.from_numpy(masks[i : i + 1])).features()[0])
