import cv2
import numpy as np
import pytest
import torch

from dkpos.geometry.camera import KinectV1, project
from dkpos.pipeline.perception import color_mask, fit_sphere_known_radius, lift_pixel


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


def test_sphere_fit_recovers_centre_from_an_occluded_cap():
    g = torch.Generator().manual_seed(0)
    cam = KinectV1()
    centre = torch.tensor([[0.05, -0.02, 1.0], [-0.1, 0.05, 1.4]], dtype=torch.float64)
    r = 0.03
    # points on the camera-facing cap, one side cut away (an occluding link)
    dirs = torch.randn(2, 800, 3, generator=g, dtype=torch.float64)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    pts = centre[:, None] + r * dirs
    to_cam = -centre / centre.norm(dim=-1, keepdim=True)
    visible = (dirs * to_cam[:, None]).sum(-1) > 0.2
    visible &= dirs[..., 0] > -0.3
    noise = 0.001 * torch.randn(pts.shape, generator=g, dtype=torch.float64)
    pts = pts + noise
    init = (pts * visible[..., None]).sum(1) / visible.sum(1, keepdim=True)
    fit, ok = fit_sphere_known_radius(pts, visible, r, init)
    assert ok.all()
    assert float((fit - centre).norm(dim=-1).max()) < 1.5e-3
    # the naive cap mean is far off
    assert float((init - centre).norm(dim=-1).min()) > 0.01
    uv = project(fit, cam)
    back = lift_pixel(uv, fit[:, 2], cam)
    torch.testing.assert_close(back, fit)


def test_sphere_fit_flags_too_few_points():
    pts = torch.zeros(1, 5, 3, dtype=torch.float64) + torch.tensor([0, 0, 1.0], dtype=torch.float64)
    valid = torch.tensor([[True, True, False, False, False]])
    centre, ok = fit_sphere_known_radius(pts, valid, 0.03, torch.tensor([[0, 0, 1.03]], dtype=torch.float64))
    assert not bool(ok[0])
    assert torch.isfinite(centre).all()


@pytest.mark.parametrize("sat,val", [(0.55, 0.45), (0.0, 0.0), (0.8, 0.1), (0.3, 0.9)])
def test_color_mask_prefilter_is_exact(rng, sat, val):
    """The sparse path equals the plain HSV cone test (float HSV, as colorsys defines it) on every pixel."""
    import colorsys

    img = rng.integers(0, 256, size=(3, 20, 30, 3), dtype=np.uint8)
    img[0, :5] = [200, 120, 40]  # some orange
    ours = color_mask(torch.from_numpy(img).permute(0, 3, 1, 2), 25.0, 18.0, sat, val)[:, 0].numpy()
    flat = img.reshape(-1, 3) / 255.0
    hsv = np.array([colorsys.rgb_to_hsv(*p) for p in flat])
    hue = hsv[:, 0] * 360
    dh = (hue - 25 + 180) % 360 - 180
    ref = (np.abs(dh) <= 18) & (hsv[:, 1] >= sat) & (hsv[:, 2] >= val) & (hsv[:, 1] > 0)
    # float round-off at the exact tolerance edges only
    edge = (np.abs(np.abs(dh) - 18) < 1e-6) | (np.abs(hsv[:, 1] - sat) < 1e-6) | (np.abs(hsv[:, 2] - val) < 1e-6)
    np.testing.assert_array_equal(ours.reshape(-1)[~edge], ref[~edge])
    assert ours.reshape(-1)[~edge].any()
