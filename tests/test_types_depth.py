"""RGBDSequence with metric depth: exactly one of raw_depth and depth, metric_depth() either way, select / to /
stacking for both, bad metric depth refused naming the field; the pipeline takes metric frames as raw ones."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.geometry.camera import METRIC_DEPTH_LIMIT, DepthModel, KinectV1, raw_to_depth
from dkpos.io import stack_sequences
from dkpos.types import RGBDSequence

H, W = 6, 8


def frames(B=2, T=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = torch.randint(0, 256, (B, T, 3, H, W), generator=g, dtype=torch.uint8)
    raw = torch.randint(300, 1100, (B, T, 1, H, W), generator=g)
    raw[..., 0, 0] = 2047
    depth = torch.rand(B, T, 1, H, W, generator=g) * 8 + 0.2
    depth[..., 1, 1] = math.nan
    return rgb, raw, depth


CAM = KinectV1(width=W, height=H)


def test_exactly_one_depth():
    rgb, raw, depth = frames()
    with pytest.raises(ValueError, match="raw_depth, depth: expected exactly one of them .* got neither"):
        RGBDSequence(rgb)
    with pytest.raises(ValueError, match="got both"):
        RGBDSequence(rgb, raw, CAM, depth=depth)
    assert RGBDSequence(rgb, raw, CAM).is_metric is False
    assert RGBDSequence(rgb, camera=CAM, depth=depth).is_metric is True


def test_metric_depth_either_way():
    rgb, raw, depth = frames()
    seq = RGBDSequence(rgb, raw, CAM)
    ref = raw_to_depth(raw.double(), CAM)  # the model, in float64
    got = seq.metric_depth(torch.float64)
    assert torch.equal(torch.isnan(got), torch.isnan(ref)) and torch.equal(got.nan_to_num(0), ref.nan_to_num(0))
    assert torch.equal(seq.metric_depth().nan_to_num(0), ref.float().nan_to_num(0))  # float32, rounded once
    met = RGBDSequence(rgb, camera=CAM, depth=depth)
    assert met.metric_depth() is depth and met.metric_depth(torch.float64).dtype == torch.float64


def test_select_to_and_stacking_keep_metric_depth():
    rgb, raw, depth = frames(B=3)
    met = RGBDSequence(rgb, camera=CAM, depth=depth, meta={"frame_indices": torch.arange(3)})
    sub = met.select([2, 0])
    assert sub.raw_depth is None and torch.equal(sub.depth.nan_to_num(0), depth[[2, 0]].nan_to_num(0))
    moved = met.to("cpu")
    assert moved.raw_depth is None and torch.equal(moved.depth.nan_to_num(0), depth.nan_to_num(0))
    a = RGBDSequence(rgb[:1], camera=CAM, depth=depth[:1])
    b = RGBDSequence(rgb[1:2, :2], camera=CAM, depth=depth[1:2, :2])
    out = stack_sequences([a, b], "max")
    assert out.raw_depth is None and out.depth.shape == (2, 3, 1, H, W)
    assert torch.equal(out.depth[1, 2].nan_to_num(0), depth[1, 1].nan_to_num(0))  # padding repeats the last frame
    # a raw sequence beside a metric one: both in metres
    mixed = stack_sequences([RGBDSequence(rgb[:1], raw[:1], CAM), a])
    assert mixed.raw_depth is None
    assert torch.equal(mixed.depth[0].nan_to_num(0), raw_to_depth(raw[:1].double(), CAM)[0].float().nan_to_num(0))


@pytest.mark.parametrize(
    "value, message",
    [
        (0.0, "no reading: NaN"),
        (-0.5, "> 0"),
        (math.inf, "at most 100 m"),
        (-math.inf, "> 0"),
        (700.0, "raw Kinect readings go in as an integer tensor"),
        (1500.0, "millimetres: divide by 1000"),
    ],
)
def test_bad_metric_depth_is_refused_naming_it(value, message):
    rgb, _, depth = frames()
    depth[0, 1, 0, 2, 3] = value
    with pytest.raises(ValueError, match=message) as e:
        RGBDSequence(rgb, camera=CAM, depth=depth)
    assert str(e.value).startswith("depth:")


def test_wrong_dtypes_name_the_field():
    rgb, raw, depth = frames()
    with pytest.raises(TypeError, match="depth: expected float metric depth .* raw_depth="):
        RGBDSequence(rgb, camera=CAM, depth=raw)
    with pytest.raises(TypeError, match="raw_depth: expected integer raw readings, got torch.float32 .*depth="):
        RGBDSequence(rgb, depth, CAM)
    with pytest.raises(ValueError, match="depth: expected"):
        RGBDSequence(rgb, camera=CAM, depth=depth[:, :, :, :-1])
    with pytest.raises(ValueError, match="camera: its depth model is 'linear'"):
        RGBDSequence(rgb, raw, KinectV1(width=W, height=H, depth=DepthModel.metric(5000.0)))


@settings(max_examples=50, deadline=None)
@given(
    values=st.lists(
        st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32), st.just(math.nan)), min_size=48, max_size=48
    )
)
def test_any_float_frame_is_accepted_or_refused_by_its_values(values):
    rgb, _, _ = frames(B=1, T=1)
    depth = torch.tensor(values, dtype=torch.float32).reshape(1, 1, 1, H, W)
    known = depth[~torch.isnan(depth)]
    ok = bool(((known > 0) & (known <= METRIC_DEPTH_LIMIT)).all())
    if ok:
        assert RGBDSequence(rgb, camera=CAM, depth=depth).metric_depth() is depth
    else:
        with pytest.raises(ValueError, match="^depth: "):
            RGBDSequence(rgb, camera=CAM, depth=depth)


def test_the_pipeline_takes_metric_frames_as_it_takes_raw_ones():
    """The same frames as raw readings and as the metres the pipeline's raw table gives: the same output."""
    from dkpos.pipeline.positioning import PositioningPipeline
    from tests.reliability._recordings import small_sequence

    raw_seq = small_sequence()
    lut = raw_to_depth(torch.arange(2048), raw_seq.camera).to(torch.float32)  # as the session converts raw
    met = RGBDSequence(
        raw_seq.rgb, None, raw_seq.camera, raw_seq.fps, None, raw_seq.ground_truth, {}, lut[raw_seq.raw_depth]
    )
    pipeline = PositioningPipeline()
    q = raw_seq.ground_truth["q"]
    a = pipeline(raw_seq, q=q, generator=torch.Generator().manual_seed(1))
    b = pipeline(met, q=q, generator=torch.Generator().manual_seed(1))
    for name in ("eec_px", "eec_base", "tc_px", "tc_base", "error_base", "status"):
        torch.testing.assert_close(getattr(b, name), getattr(a, name), rtol=0, atol=0, equal_nan=True)
    session = pipeline.start(1, raw_seq.camera, raw_seq.ground_truth["T_base_cam"])
    with pytest.raises(ValueError, match="depth: expected metric depth in metres"):
        session.observe(raw_seq.rgb[:, 0], raw_seq.raw_depth[:, 0].float())  # raw readings in a float tensor
