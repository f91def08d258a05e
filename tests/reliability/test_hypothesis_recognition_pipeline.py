"""Hypothesis over the public API of recognition, control and the positioning session.

For random shapes, dtypes, NaN/inf and empty or size-1 batches: no crash (only ValueError/TypeError
naming an argument), no NaN from finite input, per-sample failures as statuses.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
DTYPES = st.sampled_from([torch.float32, torch.float64])
SPECIALS = st.sampled_from([None, math.nan, math.inf, -math.inf])


def _names_an_argument(e: Exception, *names: str) -> bool:
    return isinstance(e, (ValueError, TypeError)) and any(n in str(e) for n in names)


@functools.lru_cache(maxsize=1)
def _classifier():
    from dkpos.recognition import load_default_classifier

    return load_default_classifier()


def _features(B: int, dtype, special, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(B, 7, generator=g, dtype=torch.float64).to(dtype)
    if special is not None and B:
        x[B // 2, seed % 7] = special
    return x


@FAST
@given(B=st.integers(0, 5), dtype=DTYPES, special=SPECIALS, seed=st.integers(0, 10**6), masked=st.booleans())
def test_classify(B, dtype, special, seed, masked):
    clf = _classifier()
    x = _features(B, dtype, special, seed)
    valid = None
    if masked:
        valid = torch.isfinite(x).all(1)
    try:
        d = clf.classify(x, valid)
    except Exception as e:  # noqa: BLE001
        assert special is not None and not masked, f"finite or masked input refused: {e!r}"
        assert _names_an_argument(e, "features"), repr(e)
        return
    assert d.label.shape == d.score.shape == d.recognised.shape == (B,)
    assert not bool(d.score.isnan().any())
    ok = torch.isfinite(x).all(1) if valid is None else valid
    assert bool(((d.label >= 0) & (d.label < 3))[ok].all()) and bool((d.label[~ok] == -1).all())


@FAST
@given(B=st.integers(0, 4), H=st.integers(1, 24), W=st.integers(1, 24), seed=st.integers(0, 10**6))
def test_classify_masks(B, H, W, seed):
    g = torch.Generator().manual_seed(seed)
    masks = torch.rand(B, 1, H, W, generator=g) > 0.5
    d = _classifier().classify_masks(masks)
    assert d.label.shape == (B,) and not bool(d.score.isnan().any())


@FAST
@given(N=st.integers(0, 6), F=st.integers(1, 5), dtype=DTYPES, special=SPECIALS, seed=st.integers(0, 10**6))
def test_min_max_scaler(N, F, dtype, special, seed):
    from dkpos.recognition import MinMaxScaler

    g = torch.Generator().manual_seed(seed)
    x = (torch.randn(N, F, generator=g, dtype=torch.float64) * 10).to(dtype)
    if special is not None and N:
        x[0, 0] = special
    s = MinMaxScaler(F)
    try:
        y = s.fit_transform(x)
    except Exception as e:  # noqa: BLE001
        assert N == 0 or special is not None, f"finite input refused: {e!r}"
        assert _names_an_argument(e, "x"), repr(e)
        return
    assert torch.isfinite(y).all()
    assert bool((y >= -1e-6).all() and (y <= 1 + 1e-6).all())


@FAST
@given(B=st.integers(0, 5), dtype=DTYPES, kind=st.sampled_from(["paper", "onehot"]), special=SPECIALS)
def test_output_coding(B, dtype, kind, special):
    from dkpos.recognition import OutputCoding

    c = OutputCoding(kind)
    out = torch.linspace(-1, 2, B * 3, dtype=dtype).reshape(B, 3)
    if special is not None and B:
        out[0, 1] = special
    d = c.decide(out)
    assert not bool(d.score.isnan().any())
    finite = torch.isfinite(out).all(1)
    assert bool((d.label[~finite] == -1).all()) and bool((d.label[finite] >= 0).all())
    p = c.soft_assign(out[finite])
    assert torch.isfinite(p).all()


@functools.lru_cache(maxsize=1)
def _arm():
    from dkpos.kinematics import paper_arm

    return paper_arm()


@FAST
@given(B=st.integers(0, 4), special=SPECIALS, seed=st.integers(0, 10**6), scale=st.sampled_from([0.1, 1.0, 1e3]))
def test_control_step(B, special, seed, scale):
    from dkpos.pipeline.control import ControlConfig, control_step

    arm = _arm()
    g = torch.Generator().manual_seed(seed)
    q = arm.random_configurations(B, generator=g, dtype=torch.float64)
    goal = arm.forward_kinematics(q)[:, :3, 3] + scale * (torch.rand(B, 3, generator=g, dtype=torch.float64) - 0.5)
    if special is not None and B:
        goal[0, 2] = special
    try:
        step = control_step(arm, q, goal, ControlConfig())
    except Exception as e:  # noqa: BLE001
        assert special is not None, f"finite goal refused: {e!r}"
        assert _names_an_argument(e, "goal", "position"), repr(e)
        return
    assert step.q.shape == (B, arm.n) and torch.isfinite(step.q).all(), "joints stay finite, whatever the goal"
    if special is not None and B:
        assert not bool(step.reachable[0]), "a non-finite goal is unreachable, per sample"


@functools.lru_cache(maxsize=1)
def _pipeline():
    from dkpos.pipeline.positioning import PositioningPipeline

    return PositioningPipeline()


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    B=st.integers(0, 2),
    size=st.sampled_from([(8, 6), (32, 24), (64, 48)]),
    T=st.integers(1, 5),
    seed=st.integers(0, 10**6),
    float_rgb=st.booleans(),
)
def test_session_on_random_frames(B, size, T, seed, float_rgb):
    """Random images and raw depth through the whole chain: statuses, never a crash or NaN where a value is due."""
    from dkpos.geometry.camera import KinectV1
    from dkpos.pipeline.positioning import Status

    W, H = size
    cam = dataclasses.replace(KinectV1(), width=W, height=H, cx=W / 2, cy=H / 2, fx=float(W), fy=float(W))
    g = torch.Generator().manual_seed(seed)
    T_base_cam = torch.eye(4, dtype=torch.float64).expand(B, 4, 4)
    session = _pipeline().start(B, cam, T_base_cam)
    for _ in range(T):
        rgb = torch.randint(0, 256, (B, 3, H, W), generator=g, dtype=torch.uint8)
        if float_rgb:
            rgb = rgb.float() / 255
        raw = torch.randint(0, 2048, (B, 1, H, W), generator=g)
        session.observe(rgb, raw, _arm().random_configurations(B, generator=g, dtype=torch.float64))
    out = session.finish()
    assert out.status.shape == (B,)
    assert all(int(s) in set(map(int, Status)) for s in out.status)
    assert out.eec_base.shape == (B, T, 3)
    positioned = out.status == Status.POSITIONED
    assert bool(torch.isfinite(out.tc_base[positioned]).all())


def test_the_session_refuses_a_camera_that_does_not_match_its_frames():
    from dkpos.geometry.camera import KinectV1

    session = _pipeline().start(1, KinectV1(), torch.eye(4, dtype=torch.float64)[None])
    with pytest.raises(ValueError, match="camera"):
        session.observe(torch.zeros(1, 3, 12, 16, dtype=torch.uint8), torch.zeros(1, 1, 12, 16, dtype=torch.int64))
