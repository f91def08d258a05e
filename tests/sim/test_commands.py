"""``dkpos render``: writes a readable native sequence, a contact sheet and an animation."""

import pytest
import torch
from PIL import Image

from dkpos.cli import main
from dkpos.geometry.camera import KinectV1
from dkpos.io.native import read_sequence
from dkpos.sim.renderer import downscaled_camera


def test_render_paper_scene(tmp_path):
    out = tmp_path / "paper"
    rc = main(["render", "--out", str(out), "--frames", "4", "--set", "image_scale=4", "--seed", "1"])
    assert rc == 0
    seq = read_sequence(out)
    assert seq.rgb.shape == (1, 4, 3, 120, 160) and seq.raw_depth.shape == (1, 4, 1, 120, 160)
    # the TC lands at the paper's (507, 306), mapped to the 1/4 image
    tc = seq.ground_truth["tc_px"][0].double()
    torch.testing.assert_close(
        tc, torch.tensor([(507 + 0.5) / 4 - 0.5, (306 + 0.5) / 4 - 0.5], dtype=torch.float64), atol=1e-4, rtol=0
    )
    sheet = Image.open(out / "contact_sheet.png")
    assert sheet.size == (80 * 4, 60 * 2)
    gif = Image.open(out / "animation.gif")
    assert gif.n_frames == 2


def test_render_random_scenes(tmp_path):
    rc = main(
        [
            "render",
            "--out",
            str(tmp_path),
            "--scene",
            "random",
            "--num-scenes",
            "2",
            "--frames",
            "2",
            "--set",
            "image_scale=8",
            "--no-preview",
            "--ideal",
        ]
    )
    assert rc == 0
    for i in range(2):
        seq = read_sequence(tmp_path / f"scene_{i:03d}")
        assert seq.num_frames == 2 and seq.image_size == (60, 80)
        assert not (tmp_path / f"scene_{i:03d}" / "contact_sheet.png").exists()


def test_render_bad_config(tmp_path, capsys):
    assert main(["render", "--out", str(tmp_path), "--set", "sensor.rgb_noise_std=-1"]) == 2
    assert "rgb_noise_std" in capsys.readouterr().err
    assert main(["render", "--out", str(tmp_path), "--set", "nonsense=1"]) == 2
    assert main(["render", "--out", str(tmp_path), "--frames", "0"]) == 2


def test_downscaled_camera_keeps_the_field_of_view():
    c = KinectV1()
    s = downscaled_camera(c, 4)
    assert (s.width, s.height) == (160, 120)
    # a pixel corner maps to the same ray: (u_full + 0.5)/4 - 0.5
    u = 100.0
    assert ((u - c.cx) / c.fx) == pytest.approx((((u + 0.5) / 4 - 0.5) - s.cx) / s.fx)
    assert downscaled_camera(c, 1) is c
