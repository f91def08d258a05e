import torch

from dkpos.geometry.camera import KinectV1
from dkpos.types import RGBDSequence


def make_sequence(B=2, T=5, H=12, W=16, seed=0, timestamps=False, camera=None) -> RGBDSequence:
    """A synthetic batch with every kind of ground truth dkpos uses (random, independent of our writers)."""
    g = torch.Generator().manual_seed(seed)
    rgb = torch.randint(0, 256, (B, T, 3, H, W), generator=g, dtype=torch.uint8)
    raw = torch.randint(0, 2048, (B, T, 1, H, W), generator=g)
    raw[:, :, :, 0, 0] = 2047  # "no reading" pixels
    depth = torch.rand(B, T, 1, H, W, generator=g, dtype=torch.float64) * 4 + 0.5
    depth[:, :, :, 1, 1] = float("nan")
    gt = {
        "q": torch.randn(B, T, 5, generator=g),
        "eec_base": torch.randn(B, T, 3, generator=g, dtype=torch.float64),
        "eec_px": torch.rand(B, T, 2, generator=g) * W,
        "tc_base": torch.randn(B, 3, generator=g),
        "tc_px": torch.rand(B, 2, generator=g) * W,
        "target_class": torch.randint(0, 3, (B,), generator=g),
        "T_base_cam": torch.eye(4, dtype=torch.float64).expand(B, 4, 4).clone(),
        "depth": depth,
        "instance": torch.randint(0, 4, (B, T, 1, H, W), generator=g),
    }
    ts = None
    if timestamps:
        ts = 1305031102.175304 + torch.cumsum(torch.rand(B, T, generator=g, dtype=torch.float64) * 0.01 + 0.03, 1)
    return RGBDSequence(
        rgb, raw, camera or KinectV1(width=W, height=H), 30.0, ts, gt, {"seed": seed, "scene": "synthetic"}
    )


def assert_same_truth(a: dict, b: dict):
    assert set(a) == set(b)
    for k in a:
        assert a[k].dtype == b[k].dtype, k
        assert a[k].shape == b[k].shape, k
        assert torch.equal(
            torch.isnan(a[k]) if a[k].is_floating_point() else a[k],
            torch.isnan(b[k]) if b[k].is_floating_point() else b[k],
        ), k
        if a[k].is_floating_point():
            m = ~torch.isnan(a[k])
            assert torch.equal(a[k][m], b[k][m]), k


#: How closely each format keeps a sequence's metric depth (m): TUM's PNG unit is 0.2 mm (half of it, plus
#: float32's rounding of metres up to 8 m); the native and PCD formats store float32 metres as they are.
METRIC_ATOL = {"tum": 1e-4 + 1e-6, "pcd": 0.0, "native": 0.0}


def assert_same_depth(back, ref, fmt: str):
    """``back`` holds ``ref``'s depth: its raw readings where the format keeps raw readings, else its metres
    (:meth:`~dkpos.types.RGBDSequence.metric_depth`) to the format's :data:`METRIC_ATOL`."""
    if back.raw_depth is not None and ref.raw_depth is not None:
        assert torch.equal(back.raw_depth, ref.raw_depth)
        return
    # float32 metres, as the readers give them
    a, b = back.metric_depth(torch.float32).double(), ref.metric_depth(torch.float32).double()
    assert torch.equal(torch.isnan(a), torch.isnan(b))
    ok = ~torch.isnan(b)
    if bool(ok.any()):
        assert float((a[ok] - b[ok]).abs().max()) <= METRIC_ATOL[fmt]
