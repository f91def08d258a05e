"""Hostile-input probes of ``dkpos.vision``: the image stages' public API.

The vision rows of section 3 of the reliability probe (``shared/notes/reliability-probe.md``: NaN
through the image ops, the NaN frame and the threshold <= 0 of three-frame differencing, a reversed
Canny pair, Otsu and the target centroid on NaN grey, the empty batch of ``shape_features``, an input
on another device), and the rest of each fault class over every vision op: the empty and size-1
batch, mixed devices and dtypes, non-finite parameters, soft masks at NaN pixels, sizes that would
hang. The rule they check is the "NaN policy" section of ``docs/DESIGN.md``: image ops propagate a
NaN pixel to the windows that hold it, mask ops never make it foreground (hard False, soft exactly
0, zero gradient), parameters must be finite.
"""

from __future__ import annotations

import torch

from tests.reliability._probe import register

AREA = "vision"
NAN, INF = float("nan"), float("inf")


def _frames(b: int = 2, h: int = 6, w: int = 7, dtype=torch.float64, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return [torch.rand(b, 1, h, w, generator=g, dtype=dtype) for _ in range(3)]


def _window(h: int, w: int, i: int, j: int, r: int = 1) -> torch.Tensor:
    """``(h,w)`` bool: the pixels whose ``(2r+1)^2`` window holds pixel ``(i, j)``."""
    m = torch.zeros(h, w, dtype=torch.bool)
    m[max(0, i - r) : i + r + 1, max(0, j - r) : j + r + 1] = True
    return m


# ---------------------------------------------------------------------------------- NaN through image ops


def _nan_image(c: int = 1):
    x = torch.rand(1, c, 6, 7, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    x[0, :, 2, 3] = NAN
    return x


@register(AREA, "to_gray: a NaN pixel stays NaN there and nowhere else", ok=lambda r: r)
def _():
    from dkpos.vision import to_gray

    x = _nan_image(3)
    g = to_gray(x)[0, 0]
    ref = to_gray(torch.nan_to_num(x, 0.5))[0, 0]
    nan = torch.isnan(g)
    return bool(nan[2, 3]) and int(nan.sum()) == 1 and torch.equal(g[~nan], ref[~nan])


@register(AREA, "to_gray: an inf channel gives no crash and no NaN elsewhere", ok=lambda r: r)
def _():
    from dkpos.vision import to_gray

    x = _nan_image(3).nan_to_num(0.5)
    x[0, 1, 0, 0] = INF
    g = to_gray(x)[0, 0]
    return bool(torch.isinf(g[0, 0])) and bool(torch.isfinite(g.flatten()[1:]).all())


for _k in (3, 5, 7):

    @register(AREA, f"median_blur k={_k}: NaN exactly in the windows that hold the NaN pixel", ok=lambda r: r)
    def _(k=_k):
        from dkpos.vision import median_blur

        y = median_blur(_nan_image(), k)[0, 0]
        return torch.equal(torch.isnan(y), _window(6, 7, 2, 3, k // 2))


@register(AREA, "erode float: NaN exactly in the windows that hold the NaN pixel", ok=lambda r: r)
def _():
    from dkpos.vision import erode

    y = erode(_nan_image(), 3)[0, 0]
    return torch.equal(torch.isnan(y), _window(6, 7, 2, 3))


@register(AREA, "fuse_edges: a NaN image pixel stays NaN, the rest is in [0,1]", ok=lambda r: r)
def _():
    from dkpos.vision import fuse_edges

    x = _nan_image()
    y = fuse_edges(x, torch.zeros_like(x, dtype=torch.bool))[0, 0]
    nan = torch.isnan(y)
    return int(nan.sum()) == 1 and bool(nan[2, 3]) and bool(((y[~nan] >= 0) & (y[~nan] <= 1)).all())


# ------------------------------------------------------------------------------- three-frame differencing


@register(AREA, "three_frame_difference hard: a NaN pixel never moves, the rest follows the rule", ok=lambda r: r)
def _():
    from dkpos.vision import three_frame_difference

    f = _frames()
    f[1][0, 0, 2, 3] = NAN
    m = three_frame_difference(*f, threshold=0.05)
    d1, d2 = (f[1] - f[0]).abs(), (f[2] - f[1]).abs()
    ref = (d1 > 0.05) & (d2 > 0.05)
    return m.dtype == torch.bool and not bool(m[0, 0, 2, 3]) and torch.equal(m, ref)


@register(AREA, "three_frame_difference soft: 0 at a NaN pixel, finite mask and gradients", ok=lambda r: r)
def _():
    from dkpos.vision import three_frame_difference

    f = [x.requires_grad_(True) for x in _frames()]
    with torch.no_grad():
        f[1][0, 0, 2, 3] = NAN
    m = three_frame_difference(*f, threshold=0.05, temperature=0.01)
    m.sum().backward()
    return (
        bool(m[0, 0, 2, 3] == 0)
        and bool(torch.isfinite(m).all())
        and all(bool(torch.isfinite(x.grad).all()) for x in f)
    )


@register(AREA, "three_frame_difference soft: an all-NaN frame gives an all-zero mask", ok=lambda r: r)
def _():
    from dkpos.vision import three_frame_difference

    f = _frames()
    f[2] = torch.full_like(f[2], NAN)
    m = three_frame_difference(*f, threshold=0.05, temperature=0.01)
    return bool((m == 0).all())


@register(AREA, "motion_masks soft: NaN frame pixels give 0, not NaN", ok=lambda r: r)
def _():
    from dkpos.vision import motion_masks

    s = torch.rand(1, 4, 1, 5, 5, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    s[0, 1, 0, 2, 2] = NAN
    m = motion_masks(s, 0.05, temperature=0.01)
    return bool(torch.isfinite(m).all()) and bool(m[0, 0, 0, 2, 2] == 0) and bool(m[0, 1, 0, 2, 2] == 0)


for _t in (-1.0, 0.0, 1.0, 2.0, NAN, INF):

    @register(AREA, f"three_frame_difference(threshold={_t})", names="threshold")
    def _(t=_t):
        from dkpos.vision import three_frame_difference

        return three_frame_difference(*_frames(), threshold=t)


@register(AREA, "motion_masks uint8 (threshold=0)", names="threshold")
def _():
    from dkpos.vision import motion_masks

    return motion_masks(torch.zeros(1, 3, 1, 4, 4, dtype=torch.uint8), threshold=0.0)


@register(AREA, "frame_difference_mask(threshold=-1)", names="threshold")
def _():
    from dkpos.vision import frame_difference_mask

    a, b, _ = _frames()
    return frame_difference_mask(a, b, threshold=-1.0)


@register(AREA, "MotionDetector(threshold=-1) on frames", names="threshold")
def _():
    from dkpos.vision import MotionDetector

    return MotionDetector(threshold=-1.0)(torch.zeros(1, 3, 1, 4, 4, dtype=torch.uint8))


for _i, _arg in enumerate(("prev", "cur", "next")):

    @register(AREA, f"three_frame_difference: {_arg} on the meta device", names=_arg)
    def _(i=_i):
        from dkpos.vision import three_frame_difference

        f = _frames()
        f[i] = torch.zeros_like(f[i], device="meta")
        return three_frame_difference(*f)

    @register(AREA, f"three_frame_difference: {_arg} float32 among float64", names=_arg)
    def _(i=_i):
        from dkpos.vision import three_frame_difference

        f = _frames()
        f[i] = f[i].float()
        return three_frame_difference(*f)


@register(AREA, "frame_difference_mask: b on the meta device", names="b")
def _():
    from dkpos.vision import frame_difference_mask

    a, _, _ = _frames()
    return frame_difference_mask(a, torch.zeros_like(a, device="meta"))


@register(AREA, "three_frame_difference: bool frames", names="prev")
def _():
    from dkpos.vision import three_frame_difference

    z = torch.zeros(1, 1, 4, 4, dtype=torch.bool)
    return three_frame_difference(z, z, z)


@register(AREA, "motion_masks: bool sequence", names="gray_seq")
def _():
    from dkpos.vision import motion_masks

    return motion_masks(torch.zeros(1, 3, 1, 4, 4, dtype=torch.bool))


@register(AREA, "MotionDetector: int32 frames", names="frames")
def _():
    from dkpos.vision import MotionDetector

    return MotionDetector()(torch.zeros(1, 3, 3, 4, 4, dtype=torch.int32))


@register(AREA, "TargetSegmenter: bool image", names="image")
def _():
    from dkpos.vision import TargetSegmenter

    return TargetSegmenter()(torch.zeros(1, 3, 4, 4, dtype=torch.bool))


# ------------------------------------------------------------------------------------------- Canny, fusion


@register(AREA, "canny(low=150, high=50)", names=("low", "high"))
def _():
    from dkpos.vision import canny

    return canny(torch.zeros(1, 1, 8, 8, dtype=torch.uint8), 150, 50)


for _lo, _hi in ((-1.0, 50.0), (10.0, NAN), (NAN, 10.0), (10.0, INF)):

    @register(AREA, f"canny(low={_lo}, high={_hi})", names=("low", "high"))
    def _(lo=_lo, hi=_hi):
        from dkpos.vision import canny

        return canny(torch.zeros(1, 1, 8, 8, dtype=torch.uint8), lo, hi)


@register(AREA, "canny hard: no edge at a NaN pixel nor in its Sobel window", ok=lambda r: r)
def _():
    from dkpos.vision import canny

    x = _nan_image()
    return not bool(canny(x, 0.01, 0.05)[0, 0][_window(6, 7, 2, 3)].any())


@register(AREA, "canny soft: 0 around a NaN pixel, finite map and gradient", ok=lambda r: r)
def _():
    from dkpos.vision import canny

    x = _nan_image().requires_grad_(True)
    e = canny(x, 0.01, 0.05, temperature=0.01)
    e.sum().backward()
    return (
        bool((e[0, 0][_window(6, 7, 2, 3)] == 0).all())
        and bool(torch.isfinite(e).all())
        and bool(torch.isfinite(x.grad).all())
    )


@register(AREA, "fuse_edges: edges on the meta device", names="edges")
def _():
    from dkpos.vision import fuse_edges

    x = torch.zeros(1, 1, 4, 4)
    return fuse_edges(x, torch.zeros(1, 1, 4, 4, dtype=torch.bool, device="meta"))


for _name in ("alpha", "beta", "gamma"):

    @register(AREA, f"fuse_edges({_name}=nan)", names=_name)
    def _(name=_name):
        from dkpos.vision import fuse_edges

        x = torch.zeros(1, 1, 4, 4)
        return fuse_edges(x, x > 0, **{name: NAN})


# ----------------------------------------------------------------------------------------- thresholding


@register(AREA, "threshold(otsu) on an all-NaN image: all background", ok=lambda m: not bool(m.any()))
def _():
    from dkpos.vision import threshold

    return threshold(torch.full((1, 1, 8, 8), NAN))


@register(AREA, "otsu_threshold: NaN pixels take no part", ok=lambda r: r)
def _():
    from dkpos.vision import otsu_threshold

    x = torch.rand(1, 1, 8, 8, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    y = x.clone()
    y[0, 0, :3] = NAN
    return torch.equal(otsu_threshold(y), otsu_threshold(x[:, :, 3:]))


@register(AREA, "threshold soft: 0 at a NaN pixel, finite gradient to x and to a tensor T", ok=lambda r: r)
def _():
    from dkpos.vision import threshold

    x = _nan_image().requires_grad_(True)
    t = torch.tensor([0.5], dtype=torch.float64, requires_grad=True)
    m = threshold(x, t, temperature=0.05)
    m.sum().backward()
    return bool(m[0, 0, 2, 3] == 0) and bool(torch.isfinite(x.grad).all()) and bool(torch.isfinite(t.grad).all())


@register(AREA, "adaptive_threshold soft: 0 where the window holds NaN, finite gradient", ok=lambda r: r)
def _():
    from dkpos.vision import adaptive_threshold

    x = _nan_image().requires_grad_(True)
    m = adaptive_threshold(x, 3, 0.01, temperature=0.05)
    m.sum().backward()
    return bool((m[0, 0][_window(6, 7, 2, 3)] == 0).all()) and bool(torch.isfinite(x.grad).all())


@register(AREA, "adaptive_threshold hard: a pixel whose window holds NaN is background", ok=lambda r: r)
def _():
    from dkpos.vision import adaptive_threshold

    return not bool(adaptive_threshold(_nan_image(), 3, -1.0)[0, 0][_window(6, 7, 2, 3)].any())


@register(AREA, "threshold(x, nan)", names="thresh")
def _():
    from dkpos.vision import threshold

    return threshold(torch.zeros(1, 1, 4, 4), NAN)


@register(AREA, "threshold(x, tensor [inf])", names="thresh")
def _():
    from dkpos.vision import threshold

    return threshold(torch.zeros(1, 1, 4, 4), torch.tensor([INF]))


@register(AREA, "threshold: a (B,) threshold on the meta device", names="thresh")
def _():
    from dkpos.vision import threshold

    return threshold(torch.zeros(1, 1, 4, 4), torch.zeros(1, device="meta"))


@register(AREA, "adaptive_threshold(c=nan)", names="c")
def _():
    from dkpos.vision import adaptive_threshold

    return adaptive_threshold(torch.zeros(1, 1, 4, 4), 3, NAN)


@register(AREA, "otsu_from_histogram: a NaN count", names="hist")
def _():
    from dkpos.vision.segment import otsu_from_histogram

    h = torch.ones(1, 256)
    h[0, 3] = NAN
    return otsu_from_histogram(h)


@register(AREA, "otsu_from_histogram: a negative count", names="hist")
def _():
    from dkpos.vision.segment import otsu_from_histogram

    h = torch.ones(1, 256)
    h[0, 3] = -1
    return otsu_from_histogram(h)


# -------------------------------------------------------------------------------------------- centroids


@register(
    AREA,
    "target_centroid: all-NaN grey gives valid False and uv 0",
    ok=lambda r: (not r[1].any()) and bool((r[0] == 0).all()),
)
def _():
    from dkpos.vision import target_centroid

    return target_centroid(torch.full((1, 1, 8, 8), NAN), torch.ones(1, 1, 8, 8, dtype=torch.bool))


@register(AREA, "target_centroid: NaN and inf grey pixels take no part", ok=lambda r: r)
def _():
    from dkpos.vision import target_centroid

    g = torch.zeros(1, 1, 9, 9, dtype=torch.float64)
    g[0, 0, 2:5, 2:5] = 0.8
    g[0, 0, 6, 6], g[0, 0, 0, 8] = NAN, INF
    mask = torch.zeros(1, 1, 9, 9, dtype=torch.bool)
    mask[0, 0, 1:8, 1:9] = True
    uv, ok = target_centroid(g, mask, polarity="bright")
    return bool(ok.all()) and torch.allclose(uv, torch.tensor([[3.0, 3.0]], dtype=torch.float64))


@register(AREA, "target_centroid soft on NaN grey: finite uv and gradient", ok=lambda r: r)
def _():
    from dkpos.vision import target_centroid

    g = _nan_image().requires_grad_(True)
    uv, ok = target_centroid(g, torch.ones(1, 1, 6, 7, dtype=torch.bool), temperature=0.05)
    uv.sum().backward()
    return bool(torch.isfinite(uv).all()) and bool(torch.isfinite(g.grad).all())


@register(AREA, "target_centroid(threshold=nan)", names="threshold")
def _():
    from dkpos.vision import target_centroid

    return target_centroid(torch.zeros(1, 1, 4, 4), torch.ones(1, 1, 4, 4, dtype=torch.bool), threshold=NAN)


@register(AREA, "target_centroid: mask on the meta device", names="mask")
def _():
    from dkpos.vision import target_centroid

    return target_centroid(torch.zeros(1, 1, 4, 4), torch.zeros(1, 1, 4, 4, dtype=torch.bool, device="meta"))


@register(AREA, "mask_centroid: a NaN soft weight counts as 0 (no NaN uv)", ok=lambda r: r)
def _():
    from dkpos.vision import mask_centroid

    m = torch.zeros(2, 1, 5, 5, dtype=torch.float64)
    m[0, 0, 1, 1], m[0, 0, 3, 3] = NAN, 1.0
    m[1, 0, 2, 2] = NAN
    uv, ok = mask_centroid(m)
    return ok.tolist() == [True, False] and torch.equal(uv, torch.tensor([[3.0, 3.0], [0.0, 0.0]], dtype=torch.float64))


@register(AREA, "largest_component soft: a NaN value outside the kept component becomes 0", ok=lambda r: r)
def _():
    from dkpos.vision import largest_component

    m = torch.zeros(1, 1, 5, 5, dtype=torch.float64)
    m[0, 0, 0:2, 0:2] = 0.9
    m[0, 0, 4, 4] = NAN
    out = largest_component(m)
    return bool(torch.isfinite(out).all()) and abs(float(out.sum()) - 3.6) < 1e-12


@register(AREA, "TargetSegmenter(invert=True): a NaN pixel is never target", ok=lambda r: r)
def _():
    from dkpos.vision import TargetSegmenter

    x = torch.full((1, 1, 12, 12), 0.9, dtype=torch.float64)
    x[0, 0, 3:9, 3:9] = 0.1
    x[0, 0, 0, 0] = NAN
    m = TargetSegmenter(invert=True, largest=False, median_ksize=1, morphology=())(x)
    return not bool(m[0, 0, 0, 0]) and bool(m[0, 0, 5, 5])


# ----------------------------------------------------------------------------- empty and size-1 batches


def _empty_cases():
    from dkpos import vision as V

    u8 = torch.zeros(0, 1, 8, 8, dtype=torch.uint8)
    f = torch.zeros(0, 1, 8, 8)
    b = torch.zeros(0, 1, 8, 8, dtype=torch.bool)
    rgb = torch.zeros(0, 3, 8, 8, dtype=torch.uint8)
    return {
        "to_gray": (lambda: V.to_gray(rgb), (0, 1, 8, 8)),
        "median_blur": (lambda: V.median_blur(u8), (0, 1, 8, 8)),
        "sobel": (lambda: V.sobel(u8)[0], (0, 1, 8, 8)),
        "canny": (lambda: V.canny(u8, 50, 150), (0, 1, 8, 8)),
        "canny soft": (lambda: V.canny(f, 0.1, 0.3, temperature=0.1), (0, 1, 8, 8)),
        "fuse_edges": (lambda: V.fuse_edges(u8, b), (0, 1, 8, 8)),
        "three_frame_difference": (lambda: V.three_frame_difference(u8, u8, u8), (0, 1, 8, 8)),
        "motion_masks": (lambda: V.motion_masks(torch.zeros(0, 3, 1, 8, 8, dtype=torch.uint8)), (0, 1, 1, 8, 8)),
        "erode": (lambda: V.erode(b), (0, 1, 8, 8)),
        "closing soft": (lambda: V.closing(f, temperature=0.1), (0, 1, 8, 8)),
        "threshold otsu": (lambda: V.threshold(f), (0, 1, 8, 8)),
        "otsu_threshold": (lambda: V.otsu_threshold(u8), (0,)),
        "adaptive_threshold": (lambda: V.adaptive_threshold(u8), (0, 1, 8, 8)),
        "connected_components": (lambda: V.connected_components(b), (0, 1, 8, 8)),
        "largest_component": (lambda: V.largest_component(b), (0, 1, 8, 8)),
        "bounding_box": (lambda: V.bounding_box(b)[0], (0, 4)),
        "mask_centroid": (lambda: V.mask_centroid(b)[0], (0, 2)),
        "target_centroid": (lambda: V.target_centroid(u8, b)[0], (0, 2)),
        "shape_features": (lambda: V.shape_features(b)[0], (0, 7)),
        "region_properties": (lambda: V.region_properties(b).box, (0, 4)),
        "MotionDetector": (lambda: V.MotionDetector()(torch.zeros(0, 3, 3, 8, 8, dtype=torch.uint8)), (0, 1, 1, 8, 8)),
        "TargetSegmenter": (lambda: V.TargetSegmenter()(rgb), (0, 1, 8, 8)),
        "ShapeFeatures": (lambda: V.ShapeFeatures()(b)[0], (0, 7)),
    }


for _name, (_fn, _shape) in _empty_cases().items():

    @register(AREA, f"{_name}: empty batch B = 0", ok=lambda r, s=_shape: tuple(r.shape) == s)
    def _(fn=_fn):
        return fn()


@register(
    AREA,
    "shape_features on (0,1,H,W): features (0,7), valid (0,)",
    ok=lambda r: r[0].shape == (0, 7) and r[1].shape == (0,),
)
def _():
    from dkpos.vision import shape_features

    return shape_features(torch.zeros(0, 1, 8, 8, dtype=torch.bool))


@register(AREA, "size-1 batch of 1x1 images through every hard op", ok=lambda r: r)
def _():
    from dkpos import vision as V

    u8 = torch.full((1, 1, 1, 1), 7, dtype=torch.uint8)
    b = torch.ones(1, 1, 1, 1, dtype=torch.bool)
    outs = [V.median_blur(u8), V.canny(u8, 1, 2), V.erode(b), V.threshold(u8), V.adaptive_threshold(u8, 3),
            V.connected_components(b), V.largest_component(b), V.three_frame_difference(u8, u8, u8)]  # fmt: skip
    f, ok = V.shape_features(b)
    uv, ok2 = V.target_centroid(u8, b)
    return all(o.shape == (1, 1, 1, 1) for o in outs) and bool(ok.all()) and f.shape == (1, 7) and uv.shape == (1, 2)


# ------------------------------------------------------------------------------------- sizes that would hang


@register(AREA, "erode(ksize=10**9): returns at once, the same as a whole-image window", ok=lambda r: r)
def _():
    from dkpos.vision import erode

    x = torch.rand(1, 1, 6, 7, generator=torch.Generator().manual_seed(4)) > 0.3
    return torch.equal(erode(x, 10**9), erode(x, 13))


@register(AREA, "erode soft (ksize=10**9): no huge allocation, equal to a whole-image window", ok=lambda r: r)
def _():
    from dkpos.vision import erode

    x = torch.rand(1, 1, 6, 7, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    return torch.allclose(erode(x, 10**9, temperature=0.1), erode(x, 13, temperature=0.1))


@register(AREA, "opening(iterations=10**9) hard: stops at its fixed point", ok=lambda r: r)
def _():
    from dkpos.vision import opening

    x = torch.rand(1, 1, 6, 7, generator=torch.Generator().manual_seed(5)) > 0.2
    return torch.equal(opening(x, 3, iterations=10**9), opening(x, 3, iterations=20))


@register(AREA, "erode soft (iterations=10**6)", names="iterations")
def _():
    from dkpos.vision import erode

    return erode(torch.zeros(1, 1, 4, 4), 3, iterations=10**6, temperature=0.1)


@register(AREA, "erode: an element without its anchor and iterations=10**9", names="iterations")
def _():
    from dkpos.vision import erode

    k = torch.tensor([[1, 0, 1]])
    return erode(torch.zeros(1, 1, 4, 4, dtype=torch.bool), kernel=k, iterations=10**9)


@register(AREA, "erode: kernel on the meta device", names="kernel")
def _():
    from dkpos.vision import erode

    return erode(torch.zeros(1, 1, 4, 4, dtype=torch.bool), kernel=torch.ones(3, 3, device="meta"))


@register(AREA, "erode: a NaN kernel entry", names="kernel")
def _():
    from dkpos.vision import erode

    k = torch.ones(3, 3)
    k[1, 1] = NAN
    return erode(torch.zeros(1, 1, 4, 4, dtype=torch.bool), kernel=k)
