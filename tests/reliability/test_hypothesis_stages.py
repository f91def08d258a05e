"""Property tests over the public API of the vision, geometry and kinematics stages.

Random shapes (the empty and size-1 batch included), dtypes (float32, float64, uint8 where an op
takes it), NaN/inf entries and parameters in and out of range, small sizes. Every call must:

- return, or raise ``ValueError``/``TypeError`` naming one of the arguments it was given (never
  another exception: no crash);
- finish (sizes are small; nothing may loop on a value);
- return no NaN from finite input (and, for the mask and centroid ops and the solvers, no NaN at
  all: their NaN policy turns a NaN input into background, an invalid sample or a failed row).

The rule is the "NaN policy" section of ``docs/DESIGN.md``.
"""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

NAN, INF = float("nan"), float("inf")
SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FLOATS = (torch.float32, torch.float64)


def _call(names: tuple[str, ...], fn, *args, **kwargs):
    """``fn(*args, **kwargs)``, or ``None`` when it raised a ValueError/TypeError naming one of ``names``."""
    try:
        return fn(*args, **kwargs)
    except (ValueError, TypeError) as e:
        assert any(n in str(e) for n in names), f"{type(e).__name__}: {e} (names none of {names})"
        return None


def _tensors(out):
    if isinstance(out, torch.Tensor):
        yield out
    elif isinstance(out, dict):
        for v in out.values():
            yield from _tensors(v)
    elif isinstance(out, (tuple, list)):
        for v in out:
            yield from _tensors(v)
    elif hasattr(out, "__dataclass_fields__") or hasattr(out, "_fields"):
        for k in getattr(out, "_fields", None) or out.__dataclass_fields__:
            yield from _tensors(getattr(out, k))


def _no_nan(out) -> bool:
    return all(not (t.is_floating_point() and bool(torch.isnan(t).any())) for t in _tensors(out))


@st.composite
def images(draw, channels=1, dtypes=(torch.uint8,) + FLOATS, specials=True):
    """``(x, finite)``: a ``(B,C,H,W)`` image batch, B in 0..3, H and W in 1..8, maybe with NaN/inf pixels."""
    b = draw(st.integers(0, 3))
    h, w = draw(st.integers(1, 8)), draw(st.integers(1, 8))
    dtype = draw(st.sampled_from(dtypes))
    seed = draw(st.integers(0, 2**16))
    g = torch.Generator().manual_seed(seed)
    c = channels if channels is not None else draw(st.sampled_from([1, 3]))
    if dtype == torch.uint8:
        return torch.randint(0, 256, (b, c, h, w), generator=g, dtype=torch.uint8), True
    x = torch.rand(b, c, h, w, generator=g, dtype=dtype)
    finite = True
    if specials and x.numel() and draw(st.booleans()):
        n = draw(st.integers(1, max(1, x.numel() // 3)))
        idx = torch.randint(0, x.numel(), (n,), generator=g)
        x.view(-1)[idx] = draw(st.sampled_from([NAN, INF, -INF]))
        finite = False
    return x, finite


@st.composite
def params(draw, good, bad=(NAN, INF, -1.0, 0.0)):
    """A scalar parameter: mostly ``good`` values, sometimes a bad one."""
    return draw(st.one_of(st.sampled_from(good), st.sampled_from(bad)))


# ----------------------------------------------------------------------------------------------- vision


IMAGE_OPS = ("to_gray", "median_blur", "sobel", "canny", "fuse_edges", "morphology", "threshold",
             "adaptive_threshold", "otsu_threshold")  # fmt: skip


@SETTINGS
@given(op=st.sampled_from(IMAGE_OPS), data=st.data())
def test_vision_image_ops(op, data):
    from dkpos import vision as V

    x, finite = data.draw(images(channels=3 if op == "to_gray" else None))
    soft = x.is_floating_point() and data.draw(st.booleans())
    tau = data.draw(params([0.05, 0.5])) if soft else None
    names = ("x", "rgb", "image", "edges", "temperature", "ksize", "low", "high", "thresh", "block_size", "c",
             "alpha", "iterations", "kernel", "op")  # fmt: skip
    if op == "to_gray":
        out = _call(names, V.to_gray, x)
    elif op == "median_blur":
        out = _call(names, V.median_blur, x, data.draw(st.sampled_from([1, 3, 5, 7, 4, 0, -3])))
    elif op == "sobel":
        out = _call(names, V.sobel, x)
    elif op == "canny":
        scale = 1.0 if x.dtype == torch.uint8 else 1 / 255
        lo, hi = data.draw(params([20.0, 50.0, 150.0], (NAN, INF, -5.0))), data.draw(params([50.0, 150.0, 300.0]))
        out = _call(names, V.canny, x, lo * scale, hi * scale, data.draw(st.booleans()), temperature=tau)
    elif op == "fuse_edges":
        e = torch.rand(x.shape, generator=torch.Generator().manual_seed(1)) > 0.5
        out = _call(names, V.fuse_edges, x, e, data.draw(params([0.3, 0.5, 1.0], (NAN, INF))))
    elif op == "morphology":
        kind = data.draw(st.sampled_from(["erode", "dilate", "open", "close"]))
        xin = (x > 127) if x.dtype == torch.uint8 and data.draw(st.booleans()) else x
        out = _call(names, V.morphology, xin, kind, data.draw(st.sampled_from([1, 2, 3, (1, 3), 5, 10**6])),
                    iterations=data.draw(st.sampled_from([0, 1, 2, 10**9])), temperature=tau)  # fmt: skip
    elif op == "threshold":
        t = data.draw(st.sampled_from(["otsu", 0.5, 100.0, NAN, INF]))
        out = _call(names, V.threshold, x, t, temperature=tau)
    elif op == "adaptive_threshold":
        out = _call(names, V.adaptive_threshold, x, data.draw(st.sampled_from([3, 5, 1, 4])),
                    data.draw(params([2.0, 0.01], (NAN, INF))), temperature=tau)  # fmt: skip
    else:
        out = _call(names, V.otsu_threshold, x)
    if out is None:
        return
    for t in _tensors(out):
        assert t.shape[0] == x.shape[0]
    if finite:
        assert _no_nan(out)
    if op in ("canny", "threshold", "adaptive_threshold") and out is not None:
        assert _no_nan(out), "a mask op never returns NaN"


@SETTINGS
@given(data=st.data())
def test_vision_motion(data):
    from dkpos import vision as V

    x, _ = data.draw(images(channels=1))
    g = torch.Generator().manual_seed(data.draw(st.integers(0, 100)))
    frames = [x] + [x[torch.randperm(x.shape[0], generator=g)] if x.shape[0] else x for _ in range(2)]
    thr = data.draw(params([0.0118, 0.2], (NAN, INF, -1.0, 0.0, 1.0)))
    tau = data.draw(st.sampled_from([None, 0.01, 0.0, NAN]))
    names = ("prev", "cur", "next", "threshold", "temperature", "gray_seq", "frames")
    kind = data.draw(st.sampled_from(["three", "seq", "module"]))
    if kind == "three":
        out = _call(names, V.three_frame_difference, *frames, threshold=thr, temperature=tau)
    elif kind == "seq":
        out = _call(names, V.motion_masks, torch.stack(frames, 1), thr, tau)
    else:
        out = _call(names, lambda: V.MotionDetector(threshold=thr, temperature=tau)(torch.stack(frames, 1)))
    if out is not None:
        assert _no_nan(out), "a motion mask never holds NaN, whatever the frames"


@SETTINGS
@given(data=st.data())
def test_vision_masks_shapes_and_centroids(data):
    from dkpos import vision as V

    x, finite = data.draw(images(channels=1, dtypes=FLOATS))
    hard = data.draw(st.booleans())
    mask = (x > 0.4) if hard else x.clamp(0, 1)  # soft masks keep their NaN entries
    names = ("mask", "gray", "threshold", "polarity", "temperature", "connectivity")
    conn = data.draw(st.sampled_from([4, 8, 6]))
    outs = [
        _call(names, V.connected_components, mask, conn, True),
        _call(names, V.largest_component, mask, conn),
        _call(names, V.shape_features, mask),
        _call(names, V.mask_centroid, mask),
        _call(names, V.bounding_box, mask),
    ]
    gray, _ = data.draw(images(channels=1, dtypes=(torch.uint8,) + FLOATS))
    if gray.shape == mask.shape:
        tau = data.draw(st.sampled_from([None, 0.05]))
        outs.append(_call(names, V.target_centroid, gray, mask, polarity=data.draw(st.sampled_from(["auto", "dark"])),
                          temperature=tau if gray.is_floating_point() else None))  # fmt: skip
    for out in outs:
        if out is not None:
            assert _no_nan(out), "features, centroids and component masks never hold NaN"


@SETTINGS
@given(data=st.data())
def test_vision_segmenter(data):
    from dkpos import vision as V

    x, _ = data.draw(images(channels=None))
    kw = {"threshold": data.draw(st.sampled_from(["otsu", "fixed", "adaptive"])), "invert": data.draw(st.booleans())}
    if x.is_floating_point() and data.draw(st.booleans()):
        kw["temperature"] = 0.05
    out = _call(("image",), V.TargetSegmenter(**kw), x)
    assert out is not None and out.shape == (x.shape[0], 1, *x.shape[-2:]) and _no_nan(out)


# --------------------------------------------------------------------------------------------- geometry


@SETTINGS
@given(data=st.data())
def test_geometry_camera(data):
    from dkpos import geometry as G

    b, h, w = data.draw(st.integers(0, 2)), data.draw(st.integers(1, 6)), data.draw(st.integers(1, 6))
    cam = G.KinectV1(fx=40.0, fy=41.0, cx=w / 2, cy=h / 2, width=w, height=h)
    dtype = data.draw(st.sampled_from(FLOATS + (torch.int64, torch.int16, torch.bool)))
    g = torch.Generator().manual_seed(data.draw(st.integers(0, 100)))
    raw = torch.randint(-5, 2100, (b, 1, h, w), generator=g).to(dtype)
    if raw.is_floating_point() and raw.numel() and data.draw(st.booleans()):
        raw.view(-1)[0] = data.draw(st.sampled_from([NAN, INF, torch.finfo(raw.dtype).max]))
    depth = _call(("raw",), G.raw_to_depth, raw, cam)
    if depth is None:
        return
    assert depth.shape == raw.shape and bool(((depth > 0) | torch.isnan(depth)).all())
    back = _call(("raw", "depth"), G.depth_to_raw, depth, cam)
    assert back is not None and bool(((back >= 0) & (back <= 2047)).all())
    cloud = G.backproject(depth, cam)
    assert bool((torch.isnan(cloud).any(-1) == torch.isnan(depth[:, 0])).all())
    other = G.KinectV1(width=w + 1, height=h)
    assert _call(("depth",), G.backproject, depth, other) is None
    uv = torch.rand(b, 3, 2, generator=g, dtype=depth.dtype) * torch.tensor([w, h], dtype=depth.dtype)
    if uv.numel() and data.draw(st.booleans()):
        uv[0, 1, 0] = data.draw(st.sampled_from([NAN, INF, -1e9]))
    pts, ok = G.pixel_to_point(depth, uv, cam, data.draw(st.sampled_from([1, 3])))
    assert bool(torch.isfinite(pts[ok]).all()) and bool(torch.isnan(pts[~ok]).all())


@st.composite
def rigid(draw, dtype, batch=()):
    g = torch.Generator().manual_seed(draw(st.integers(0, 1000)))
    from dkpos.geometry import axis_angle_to_matrix, make_transform

    rv = (torch.rand(*batch, 3, generator=g, dtype=dtype) - 0.5) * draw(st.sampled_from([0.0, 1.0, 6.0, 1e3]))
    t = (torch.rand(*batch, 3, generator=g, dtype=dtype) - 0.5) * draw(st.sampled_from([1.0, 1e6]))
    return make_transform(axis_angle_to_matrix(rv), t)


@SETTINGS
@given(data=st.data())
def test_geometry_transforms(data):
    from dkpos import geometry as G

    dtype = data.draw(st.sampled_from(FLOATS))
    b = data.draw(st.integers(0, 3))
    T = data.draw(rigid(dtype, (b,)))
    g = torch.Generator().manual_seed(data.draw(st.integers(0, 100)))
    pts = torch.rand(b, 5, 3, generator=g, dtype=data.draw(st.sampled_from(FLOATS)))
    nan_row = data.draw(st.booleans()) and b > 0
    if nan_row:
        pts[0, 2] = NAN
    bad_T = data.draw(st.booleans()) and b > 0
    if bad_T:
        T = T.clone()
        T[0, 1, 2] = data.draw(st.sampled_from([NAN, INF]))
    names = ("T", "points", "R", "transforms[0]", "transforms[1]")
    out = _call(names, G.transform_points, T[:, None], pts)
    inv = _call(names, G.invert, T)
    comp = _call(names, G.compose, T, T)
    aa = _call(names, G.matrix_to_axis_angle, T[..., :3, :3])
    if bad_T:
        assert out is None and inv is None and comp is None and aa is None
        return
    assert inv is not None and _no_nan(inv) and _no_nan(comp) and _no_nan(aa)
    if out is not None:
        assert pts.dtype == T.dtype
        fin = torch.isfinite(pts).all(-1)
        assert bool(torch.isfinite(out[fin]).all()) and bool(torch.isnan(out[~fin]).all())
    else:
        assert pts.dtype != T.dtype


@st.composite
def clouds(draw, max_n=24):
    """``(points, valid)``: ``(B,N,3)`` with duplicates, NaN/inf points and an optional validity mask."""
    b, n = draw(st.integers(0, 3)), draw(st.integers(0, max_n))
    dtype = draw(st.sampled_from(FLOATS))
    g = torch.Generator().manual_seed(draw(st.integers(0, 10**4)))
    p = torch.rand(b, n, 3, generator=g, dtype=dtype) * draw(st.sampled_from([1e-3, 0.2, 1.0]))
    if p.numel() and draw(st.booleans()):
        p[:, : n // 2] = p[:, :1]  # duplicates
    if p.numel() and draw(st.booleans()):
        p.view(-1)[torch.randint(0, p.numel(), (max(1, p.numel() // 10),), generator=g)] = draw(
            st.sampled_from([NAN, INF])
        )
    valid = torch.rand(b, n, generator=g) > 0.2 if draw(st.booleans()) else None
    return p, valid


@SETTINGS
@given(cl=clouds(), data=st.data())
def test_geometry_clouds_and_fits(cl, data):
    from dkpos import geometry as G

    p, valid = cl
    B = p.shape[0]
    names = ("points", "valid", "k", "std_mul", "keep_ratio", "cell_size", "label", "up", "iters")
    keep = _call(names, G.statistical_outlier_removal, p, valid, data.draw(st.sampled_from([1, 3, 25, 0])),
                 data.draw(params([0.0, 1.0, 4.0], (NAN, INF, -1.0))))  # fmt: skip
    if keep is not None:
        assert keep.shape == p.shape[:2] and keep.dtype == torch.bool
    simp = _call(names, G.average_distance_simplify, p, valid, data.draw(params([0.01, 0.3], (NAN, 0.0, -1.0))),
                 data.draw(params([0.0, 0.5, 1.0], (NAN, 2.0))))  # fmt: skip
    if simp is not None:
        assert simp.shape == p.shape[:2]
    c, ok = G.cloud_centroid(p, valid)
    assert bool(torch.isfinite(c[ok]).all()) and bool(torch.isnan(c[~ok]).all())
    for fit in (G.fit_sphere, G.fit_cylinder, G.fit_box):
        out = _call(names, fit, p, valid)
        assert out is not None and out["ok"].shape == (B,)
        assert bool(torch.isfinite(out["center"][out["ok"]]).all())
    label = torch.tensor(data.draw(st.lists(st.sampled_from([-1, 0, 1, 2, 3, 7]), min_size=B, max_size=B)),
                         dtype=torch.long)  # fmt: skip
    prim = _call(names, G.primitive_centroid, p, valid, label, select=data.draw(st.sampled_from(["label", "residual"])))
    if prim is None:
        assert bool(((label < -1) | (label > 2)).any())
    else:
        assert bool(torch.isfinite(prim["centroid"][prim["ok"]]).all())
        assert bool(((prim["shape"] >= -1) & (prim["shape"] <= 2)).all())


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cl=clouds(max_n=16), data=st.data())
def test_geometry_mesh(cl, data):
    from dkpos import geometry as G

    p, valid = cl
    voxel = data.draw(st.sampled_from([0.05, 0.1, 1e-9, NAN, 0.0]))
    meshes = _call(("points", "valid", "voxel", "k"), G.mesh_cloud, p, valid, voxel)
    if meshes is None:
        return
    assert len(meshes) == p.shape[0]
    for v, f in meshes:
        assert bool(torch.isfinite(v).all()) and (f.numel() == 0 or int(f.max()) < v.shape[0])


# ------------------------------------------------------------------------------------------- kinematics


@SETTINGS
@given(data=st.data())
def test_kinematics_fk_and_jacobian(data):
    from dkpos.kinematics import dh_matrix, paper_arm, puma560, wrap_angle

    chain = data.draw(st.sampled_from([paper_arm, puma560]))()
    b = data.draw(st.integers(0, 4))
    dtype = data.draw(st.sampled_from(FLOATS))
    g = torch.Generator().manual_seed(data.draw(st.integers(0, 100)))
    q = (torch.rand(b, chain.n, generator=g, dtype=dtype) - 0.5) * data.draw(st.sampled_from([1.0, 10.0, 1e4]))
    bad = data.draw(st.booleans()) and b > 0
    if bad:
        q[0, 0] = data.draw(st.sampled_from([NAN, INF, -INF]))
    for f in (chain.forward_kinematics, chain.jacobian, chain.link_frames):
        out = _call(("q",), f, q)
        assert (out is None) == bad
        if out is not None:
            assert out.shape[0] == b and out.dtype == dtype and _no_nan(out)
    w = _call(("x",), wrap_angle, q)
    assert (w is None) == bad
    if w is not None:
        assert bool(((w >= -math.pi - 1e-6) & (w < math.pi + 1e-6)).all())
    z = torch.zeros_like(q)
    m = _call(("a", "alpha", "d", "theta"), dh_matrix, z, z, z, q)
    assert (m is None) == bad and _no_nan(m)


@st.composite
def targets(draw):
    b = draw(st.integers(0, 4))
    dtype = draw(st.sampled_from(FLOATS))
    g = torch.Generator().manual_seed(draw(st.integers(0, 1000)))
    p = (torch.rand(b, 3, generator=g, dtype=dtype) - 0.5) * draw(st.sampled_from([0.5, 2.0, 1e30]))
    if b and draw(st.booleans()):
        far = torch.finfo(dtype).max / 8  # finite, but its square overflows
        p[draw(st.integers(0, b - 1)), draw(st.integers(0, 2))] = draw(st.sampled_from([NAN, INF, -INF, far]))
    return p


@SETTINGS
@given(p=targets(), data=st.data())
def test_kinematics_ik(p, data):
    from dkpos.kinematics import paper_arm, paper_arm_ik, paper_arm_ik_position

    finite = torch.isfinite(p).all(-1)
    pitch = data.draw(params([0.0, -1.0, 0.7], (NAN, INF)))
    sol = _call(("pitch",), paper_arm_ik, p, pitch)
    if sol is not None:
        assert bool(torch.isfinite(sol.q).all()) and not bool(sol.valid[~finite].any())
    res = _call(("preferred_pitch",), paper_arm_ik_position, p, pitch, pitch_samples=data.draw(st.sampled_from([0, 8])))
    if res is None:
        return
    assert res.q.shape == (p.shape[0], 5) and bool(torch.isfinite(res.q).all())
    assert bool(paper_arm().within_limits(res.q).all())
    assert not bool(res.valid[~finite].any()) and bool(torch.isinf(res.position_error[~finite]).all())
    # a finite target has a finite distance, however far (at most float32's range)
    assert bool(torch.isfinite(res.position_error[finite]).all())


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(p=targets())
def test_kinematics_dls(p):
    from dkpos.kinematics import dls_ik, paper_arm

    finite = torch.isfinite(p).all(-1)
    res = dls_ik(paper_arm(), p, max_iterations=20, restarts=1, generator=torch.Generator().manual_seed(0))
    assert bool(torch.isfinite(res.q).all()) and not bool(res.converged[~finite].any())
    assert bool(torch.isfinite(res.position_error[finite]).all())


@pytest.mark.parametrize("dtype", FLOATS)
def test_no_nan_from_finite_input_at_the_extremes(dtype):
    """Finite but extreme values: the largest finite float, the smallest subnormal, zeros."""
    from dkpos import geometry as G
    from dkpos import vision as V
    from dkpos.kinematics import paper_arm

    big, tiny = torch.finfo(dtype).max, torch.finfo(dtype).tiny
    x = torch.tensor([[[[0.0, tiny], [1.0, 0.5]]]], dtype=dtype)
    for out in (V.median_blur(x), V.erode(x), V.threshold(x), V.canny(x, 0.0, 0.0), V.target_centroid(x, x > 0)):
        assert _no_nan(out)
    p = torch.tensor([[[big, 0.0, 0.0], [0.0, 0.0, 0.0], [tiny, tiny, tiny], [1.0, 2.0, 3.0]]], dtype=dtype)
    assert _no_nan(G.cloud_centroid(p[:, 1:])) and _no_nan(G.fit_sphere(p[:, 1:])["ok"])
    q = torch.full((1, 5), 1e6, dtype=dtype)
    assert _no_nan(paper_arm().forward_kinematics(q))
