"""Named cameras and their depth models against the published calibrations and closed forms; camera files;
intrinsics recovered from an organized cloud."""

import json
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.config import ConfigError, load_config
from dkpos.geometry.camera import DepthModel, KinectV1, backproject, depth_step, depth_to_raw, raw_to_depth
from dkpos.geometry.cameras import CAMERA_PRESETS, camera_preset, fit_intrinsics, load_camera, resolve_camera
from dkpos.io.config import RecordingConfig

# Published intrinsics (pixels): TUM RGB-D's calibration table (file-format page: 0.1 px) and its full-precision
# values, NYU Depth v2's toolbox (camera_params.m, depth camera), the PrimeSense default, Burrus's Kinect.
PUBLISHED = {
    "tum_fr1": (517.3, 516.5, 318.6, 255.3),
    "tum_fr2": (520.9, 521.0, 325.1, 249.7),
    "tum_fr3": (535.4, 539.2, 320.1, 247.6),
    "nyu_v2": (5.8262448167737955e02, 5.8269103270988637e02, 3.1304475870804731e02, 2.3844389626620386e02),
    "primesense": (525.0, 525.0, 319.5, 239.5),
    "tum": (525.0, 525.0, 319.5, 239.5),
    "kinect_v1": (594.21, 591.04, 339.31, 242.74),
}


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_presets_are_the_published_calibrations(name):
    cam = camera_preset(name)
    tol = 0.05 if name in ("tum_fr1", "tum_fr2") else 1e-12  # TUM's table rounds fr1/fr2 to 0.1 px
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == pytest.approx(PUBLISHED[name], abs=tol)
    assert (cam.width, cam.height) == (640, 480)
    assert CAMERA_PRESETS[name] is cam and set(CAMERA_PRESETS) == set(PUBLISHED)


def test_preset_depth_models():
    assert camera_preset("kinect_v1") == KinectV1() and camera_preset("kinect_v1").depth == DepthModel()
    for name in ("tum", "tum_fr1", "tum_fr2", "tum_fr3"):
        assert camera_preset(name).depth == DepthModel.metric(5000.0)
    assert camera_preset("nyu_v2").depth == DepthModel.preset("nyu")
    with pytest.raises(ValueError, match="camera: expected one of kinect_v1, .* got 'fr3'"):
        camera_preset("fr3")


def test_the_nyu_model_is_nyus_formula():
    raw = torch.arange(2048, dtype=torch.float64)
    ours = raw_to_depth(raw, DepthModel.preset("nyu"))
    closed = 351.3 / (1092.5 - raw)  # NYU's toolbox, depth_rel2depth_abs
    ok = (raw < 1092.5) & (closed <= 10.0)  # its 10 m clamp is the model's range
    torch.testing.assert_close(ours[ok], closed[ok], rtol=1e-14, atol=0)
    assert bool(torch.isnan(ours[~ok]).all()) and bool(torch.isnan(ours[2047]))
    assert int(ok.sum()) == 1058  # raw 0..1057 (351.3 / (1092.5 - 1057) = 9.90 m; 1058: 10.18 m)
    back = depth_to_raw(ours[ok], DepthModel.preset("nyu"))
    assert torch.equal(back, raw[ok].long())
    step = depth_step(ours[ok], DepthModel.preset("nyu"))
    torch.testing.assert_close(step, closed[ok] ** 2 / 351.3, rtol=1e-12, atol=0)  # d/draw of 351.3/(c - raw)


def test_the_linear_model_is_a_metric_depth_image():
    model = DepthModel.metric(5000.0)
    v = torch.arange(65536)
    d = raw_to_depth(v.double(), model)
    assert bool(torch.isnan(d[0])) and torch.equal(d[1:], v[1:].double() * (1 / 5000.0))
    assert float(d[-1]) == pytest.approx(13.107)  # no range limit: all of 16 bits
    assert torch.equal(depth_to_raw(d, model), v)  # 0 for NaN
    assert int(depth_to_raw(torch.tensor([13.2, -1.0, math.inf]), model).abs().sum()) == 0  # past 16 bits: none
    assert torch.equal(depth_step(torch.tensor([1.0, 7.0]), model), torch.full((2,), 1 / 5000.0))
    assert model.pole == math.inf and not model.is_raw and DepthModel().is_raw
    with pytest.raises(ValueError, match="units_per_m"):
        DepthModel.metric(0)


def test_the_raw_models_are_unchanged():
    """The paper's model still gives its closed form, bit for bit the same arithmetic (the pipeline's table)."""
    raw = torch.arange(2048)
    d = raw_to_depth(raw, DepthModel())
    x = raw.float()
    ref = 0.1236 * torch.tan(3.5e-4 * x + 1.18) - 0.037
    ok = (3.5e-4 * x + 1.18 < math.pi / 2) & (raw != 2047) & (ref >= 0.4) & (ref <= 5.0)
    assert torch.equal(torch.isnan(d), ~ok) and torch.equal(d[ok], ref[ok])


def test_camera_files(tmp_path):
    (tmp_path / "fr3.yaml").write_text("preset: tum_fr3\nwidth: 320\nheight: 240\nfx: 267.7\n")
    cam = load_camera(tmp_path / "fr3.yaml")
    assert (cam.fx, cam.fy, cam.width, cam.height) == (267.7, 539.2, 320, 240)
    assert cam.depth == DepthModel.metric(5000.0)
    spec = {"fx": 582.6, "fy": 582.7, "cx": 313.0, "cy": 238.4, "depth": "nyu"}
    (tmp_path / "nyu.json").write_text(json.dumps(spec))
    cam = load_camera(tmp_path / "nyu.json")
    assert cam.depth == DepthModel.preset("nyu") and cam.fx == 582.6 and cam.width == 640
    (tmp_path / "lin.yaml").write_text("depth: {kind: linear, a: 0.001, b: 0.0, min_depth: 0.0, max_depth: .inf}\n")
    assert load_camera(tmp_path / "lin.yaml").depth == DepthModel.metric(1000.0)
    assert resolve_camera("tum_fr1") is CAMERA_PRESETS["tum_fr1"]
    assert resolve_camera(str(tmp_path / "fr3.yaml")).fx == 267.7
    assert resolve_camera({"preset": "primesense", "cx": 320.0}).cx == 320.0


@pytest.mark.parametrize(
    "text, message",
    [
        ("fx: -3\n", "fx"),
        ("focal: 500\n", "focal: unknown key"),
        ("preset: fr9\n", "preset: camera: expected one of"),
        ("depth: sonar\n", "depth: expected one of paper, magnenat, burrus, nyu, tum"),
        ("depth: {kind: cubic}\n", "kind"),
        ("fx: [1, 2\n", "not valid YAML"),
        ("- 1\n- 2\n", "expected a mapping"),
    ],
)
def test_bad_camera_files_name_the_file_and_key(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message) as e:
        load_camera(path)
    assert "bad.yaml" in str(e.value)


def test_missing_camera_files_and_specs():
    with pytest.raises(ConfigError, match="cannot read the camera file"):
        load_camera("/nonexistent/camera.yaml")
    with pytest.raises(ValueError, match="expected a preset name .* or a camera file, got 'kinect2'"):
        resolve_camera("kinect2")
    with pytest.raises(TypeError, match="camera"):
        resolve_camera(3)


def test_the_recording_config_takes_a_camera_by_name_or_file(tmp_path):
    assert RecordingConfig(camera_name="tum_fr2").resolved_camera() == camera_preset("tum_fr2")
    (tmp_path / "io.yaml").write_text("camera_name: nyu_v2\n")
    assert load_config(RecordingConfig, tmp_path / "io.yaml").resolved_camera() == camera_preset("nyu_v2")
    (tmp_path / "cam.yaml").write_text("preset: tum_fr3\n")
    cfg = load_config(RecordingConfig, None, [f"camera_name={tmp_path / 'cam.yaml'}"])
    assert cfg.resolved_camera() == camera_preset("tum_fr3")
    with pytest.raises(ConfigError, match="camera_name: camera: expected a preset name"):
        RecordingConfig(camera_name="nope")
    with pytest.raises(ConfigError, match="camera or camera_name, not both"):
        RecordingConfig(camera=KinectV1(), camera_name="tum")


@settings(max_examples=30, deadline=None)
@given(
    fx=st.floats(200, 900),
    fy=st.floats(200, 900),
    cx=st.floats(100, 500),
    cy=st.floats(80, 400),
    holes=st.floats(0, 0.8),
)
def test_fit_intrinsics_recovers_a_pinhole_camera(fx, fy, cx, cy, holes):
    g = torch.Generator().manual_seed(0)
    cam = KinectV1(fx=fx, fy=fy, cx=cx, cy=cy, width=64, height=48)
    z = torch.rand(1, 1, 48, 64, generator=g, dtype=torch.float64) * 3 + 0.5
    z[torch.rand(z.shape, generator=g, dtype=torch.float64) < holes] = math.nan
    fit = fit_intrinsics(backproject(z, cam)[0])
    # float64 points: the least squares is exact to round-off (relative 1e-12 of the pixel range)
    assert (fit.fx, fit.fy, fit.cx, fit.cy) == pytest.approx((fx, fy, cx, cy), rel=1e-9, abs=1e-8)
    assert max(fit.rms_px) < 1e-8 and fit.points == int(torch.isfinite(z).sum())


def test_fit_intrinsics_degenerate_clouds():
    one = torch.full((4, 5, 3), math.nan)
    one[1, 2] = torch.tensor([0.1, 0.2, 1.0])
    fit = fit_intrinsics(one)
    assert math.isnan(fit.fx) and math.isnan(fit.fy) and fit.points == 1
    with pytest.raises(ValueError, match="points"):
        fit_intrinsics(torch.zeros(4, 3))
    with pytest.raises(TypeError, match="points"):
        fit_intrinsics(torch.zeros(4, 5, 3, dtype=torch.int64))
    cam = fit_intrinsics(backproject(torch.ones(1, 1, 4, 5), KinectV1(width=5, height=4))[0]).camera(5, 4)
    assert isinstance(cam, KinectV1) and np.isclose(cam.fx, KinectV1().fx, rtol=1e-5)
