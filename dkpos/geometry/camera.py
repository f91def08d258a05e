"""The Kinect v1 camera: intrinsics and the raw-disparity depth model.

The paper ("Point cloud acquisition") converts the 11-bit raw reading to
depth with ``d = K tan(H d_raw + L) - O``, H = 3.5e-4 rad, K = 12.36 cm,
O = 3.7 cm, L = 1.18 rad. Those are rounded forms of Magnenat's fit; Burrus's
``1 / (a d_raw + b)`` is the other common calibration, and NYU Depth v2's
``351.3 / (1092.5 - d_raw)`` is the same inverse form. All are presets of
:class:`DepthModel`. Raw 2047 means "no reading"; readings at or past the
tangent's pole (about raw 1117 with the paper's constants) or outside the
configured range are invalid and come back as NaN. Depth images that store
metres as integers (TUM RGB-D: 5000 units per metre, 0 = no reading) are the
``"linear"`` kind. Named cameras (TUM freiburg 1-3, NYU v2, ...) and camera
files are in :mod:`dkpos.geometry.cameras`.

Pixel convention: ``u`` is the column, ``v`` the row, pixel centres at
integer coordinates (OpenCV's convention), camera frame x right, y down,
z forward (optical axis), metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Annotated, Literal

import torch
from torch import Tensor

from dkpos._checks import check_finite, check_floating, check_same_device, check_shape, check_tensor
from dkpos.config import Finite, NonNegative, Positive, Range, check_fields, check_rule
from dkpos.paper import DEPTH_H, DEPTH_K_M, DEPTH_L, DEPTH_O_M

__all__ = [
    "DepthModel",
    "KinectV1",
    "raw_to_depth",
    "depth_to_raw",
    "project",
    "backproject",
    "pixel_to_point",
    "register_depth",
    "depth_step",
    "lift_pixels",
    "mask_points",
    "raw_depth_table",
    "check_metric_depth",
    "METRIC_DEPTH_LIMIT",
]

RAW_INVALID = 2047  # the Kinect's "no reading" code
LINEAR_INVALID = 0  # "no reading" in integer depth images (TUM, OpenNI millimetres)
LINEAR_MAX = 65535  # the largest code of a 16-bit depth image

#: Largest metric depth (m) accepted as a reading: far past any RGB-D camera's range (Kinect v1 and
#: PrimeSense about 10 m; NYU's toolbox clamps at 10 m), so larger values are raw readings or
#: millimetres in a float tensor, not metres.
METRIC_DEPTH_LIMIT = 100.0


@dataclass(frozen=True)
class DepthModel:
    """Raw 11-bit disparity <-> metric depth.

    ``kind="tan"``: ``d = K tan(H raw + L) - O`` (metres, radians).
    ``kind="inverse"``: ``d = 1 / (a raw + b)`` (Burrus; NYU v2 with
    ``a = -1/351.3``, ``b = 1092.5/351.3``).
    ``kind="linear"``: ``d = a raw + b``, a depth image of integer units
    (TUM RGB-D: ``a = 1/5000`` m per unit, ``b = 0``; :meth:`metric`), where
    ``raw = 0`` is "no reading" and codes run to 65535 (16 bits).
    Every constant must be finite, ``H, K > 0``, ``a != 0`` and
    ``0 <= min_depth < max_depth`` (``max_depth`` may be ``inf``: no limit;
    ``ValueError`` naming the field otherwise).
    """

    kind: Literal["tan", "inverse", "linear"] = "tan"
    H: Positive = DEPTH_H  # rad per raw step (paper)
    K: Positive = DEPTH_K_M  # m (paper: 12.36 cm)
    O: Finite = DEPTH_O_M  # m (paper: 3.7 cm)
    L: Finite = DEPTH_L  # rad (paper)
    a: Finite = -0.0030711016  # 1/m per raw step (Burrus), non-zero; linear kind: m per unit
    b: Finite = 3.3309495161  # 1/m (Burrus); linear kind: m
    min_depth: NonNegative = 0.4  # m, nearest usable Kinect v1 reading
    max_depth: Annotated[float, Range(gt=0, finite=False)] = 5.0  # m, farthest usable reading (inf: no limit)

    def __post_init__(self) -> None:
        check_fields(self)
        check_rule(self, self.min_depth < self.max_depth, ("min_depth", "max_depth"), "min_depth < max_depth")
        # the inverse model divides by a raw step's slope
        check_rule(self, self.a != 0, "a", "a non-zero slope (1/m per raw step)")

    @staticmethod
    def preset(name: Literal["paper", "magnenat", "burrus", "nyu", "tum"]) -> DepthModel:
        """The paper's rounded constants, Magnenat's unrounded fit, Burrus's inverse model, NYU Depth v2's
        calibration, or TUM RGB-D's metric depth images (5000 units per metre)."""
        if name == "paper":
            return DepthModel()
        if name == "magnenat":
            return DepthModel(kind="tan", H=1 / 2842.5, L=1.1863)
        if name == "burrus":
            return DepthModel(kind="inverse")
        if name == "nyu":
            # NYU's toolbox (depth_rel2depth_abs): 351.3 / (1092.5 - raw) m, clamped at 10 m; that clamp is
            # the range here. Open3D's create_from_nyu_format applies the same formula.
            return DepthModel(kind="inverse", a=-1 / 351.3, b=1092.5 / 351.3, min_depth=0.0, max_depth=10.0)
        if name == "tum":
            return DepthModel.metric(5000.0)
        raise ValueError(f"preset: expected 'paper', 'magnenat', 'burrus', 'nyu' or 'tum', got {name!r}")

    @staticmethod
    def metric(units_per_m: float) -> DepthModel:
        """The depth model of a metric depth image of ``units_per_m`` integer units per metre (TUM: 5000,
        millimetre images: 1000): the ``"linear"`` kind, no range limit."""
        if isinstance(units_per_m, bool) or not isinstance(units_per_m, (int, float)) or not units_per_m > 0:
            raise ValueError(f"units_per_m: expected a positive number, got {units_per_m!r}")
        return DepthModel(kind="linear", a=1.0 / float(units_per_m), b=0.0, min_depth=0.0, max_depth=math.inf)

    @property
    def pole(self) -> float:
        """The first raw value with no finite depth (tan pole, 1/0 for the inverse model; ``inf`` for linear)."""
        if self.kind == "tan":
            return (math.pi / 2 - self.L) / self.H
        if self.kind == "linear":
            return math.inf
        return -self.b / self.a

    @property
    def is_raw(self) -> bool:
        """The model converts 11-bit Kinect readings (tan or inverse), not units of a metric depth image."""
        return self.kind != "linear"


@dataclass(frozen=True)
class KinectV1:
    """Kinect v1 depth camera: pinhole intrinsics (pixels) and the depth model.

    Defaults are Burrus's depth-camera calibration (REFERENCE.md); the RGB
    camera's are in :meth:`rgb`. ``rgb_offset`` is the baseline (m) from the
    IR camera to the RGB camera along x, used for registration. Every value
    must be finite, the focal lengths positive and ``width``/``height`` ints
    >= 0 (``ValueError``/``TypeError`` naming the field otherwise); ``width x
    height`` is the size of the images the camera takes, which
    :func:`backproject` and :func:`pixel_to_point` check.
    """

    fx: Positive = 594.21  # focal lengths (pixels)
    fy: Positive = 591.04
    cx: Finite = 339.31  # principal point (pixels)
    cy: Finite = 242.74
    width: Annotated[int, Range(ge=0, le=100_000)] = 640  # image size (pixels); 0: a camera of empty frames
    height: Annotated[int, Range(ge=0, le=100_000)] = 480
    depth: DepthModel = field(default_factory=DepthModel)
    rgb_offset: Finite = 0.025  # m

    def __post_init__(self) -> None:
        check_fields(self)

    @staticmethod
    def rgb() -> KinectV1:
        """The Kinect v1 RGB camera's intrinsics (Burrus)."""
        return KinectV1(fx=529.22, fy=525.56, cx=328.94, cy=267.48)

    @staticmethod
    def primesense_default() -> KinectV1:
        """The common 525/525/319.5/239.5 intrinsics."""
        return KinectV1(fx=525.0, fy=525.0, cx=319.5, cy=239.5)

    def with_depth_model(self, name: Literal["paper", "magnenat", "burrus", "nyu", "tum"]) -> KinectV1:
        return replace(self, depth=DepthModel.preset(name))

    def intrinsic_matrix(self, dtype: torch.dtype = torch.float64, device=None) -> Tensor:
        """``(3,3)`` pinhole matrix K."""
        return torch.tensor(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=dtype, device=device
        )


def _model(model: DepthModel | KinectV1) -> DepthModel:
    if isinstance(model, KinectV1):
        return model.depth
    if not isinstance(model, DepthModel):
        raise TypeError(f"model: expected a DepthModel or a KinectV1, got {type(model).__name__}")
    return model


def _camera(name: str, camera: object) -> KinectV1:
    if not isinstance(camera, KinectV1):
        raise TypeError(f"{name}: expected a KinectV1, got {type(camera).__name__}")
    return camera


def _check_image_size(name: str, depth: Tensor, camera: KinectV1, camera_name: str = "camera") -> None:
    """The depth image must have the size of the camera's images: other intrinsics give wrong points."""
    H, W = depth.shape[-2], depth.shape[-1]
    if (H, W) != (camera.height, camera.width):
        raise ValueError(
            f"{name}: expected {camera.height}x{camera.width} (H x W) images like {camera_name} "
            f"({camera.width}x{camera.height}), got {H}x{W} (scale the intrinsics with the image)"
        )


def raw_to_depth(raw: Tensor, model: DepthModel | KinectV1 = DepthModel()) -> Tensor:
    """Metric depth (m) of raw Kinect readings, NaN where invalid.

    Args:
        raw: raw 11-bit readings, any shape, integer or float dtype (not bool:
            a mask is no reading). NaN or infinite raw values are invalid readings.
        model: the depth model (or a camera carrying one).

    Returns:
        depth in metres, same shape, float (the input's float dtype, else the
        default dtype). NaN for raw 2047, negative raw, raw at or past the
        pole, and depth outside ``[min_depth, max_depth]``; for the linear
        kind, NaN for ``raw <= 0`` (0 is "no reading") instead of 2047.
    """
    check_tensor("raw", raw)
    if raw.dtype == torch.bool or raw.is_complex():
        raise TypeError(f"raw: expected integer or floating raw readings, got {raw.dtype}")
    m = _model(model)
    x = raw if raw.is_floating_point() else raw.to(torch.get_default_dtype())
    if m.kind == "tan":
        arg = m.H * x + m.L
        ok = (arg < math.pi / 2) & (x >= 0) & (x != RAW_INVALID)
        d = m.K * torch.tan(torch.where(ok, arg, torch.zeros_like(arg))) - m.O
    elif m.kind == "linear":
        ok = x > LINEAR_INVALID
        d = m.a * x + m.b
    else:
        den = m.a * x + m.b
        ok = (den > 0) & (x >= 0) & (x != RAW_INVALID)
        d = 1.0 / torch.where(ok, den, torch.ones_like(den))
    ok = ok & (d >= m.min_depth) & (d <= m.max_depth) & torch.isfinite(x)
    return torch.where(ok, d, torch.full_like(d, float("nan")))


def raw_depth_table(model: DepthModel | KinectV1 = DepthModel(), dtype: torch.dtype = torch.float64) -> Tensor:
    """``(2048,)`` metres of every 11-bit raw reading (NaN where invalid), computed in float64 and cast
    to ``dtype``: indexing it converts a raw frame exactly, without a ``tan`` per pixel."""
    return raw_to_depth(torch.arange(RAW_INVALID + 1, dtype=torch.float64), model).to(dtype)


def check_metric_depth(name: str, depth: Tensor, limit: float = METRIC_DEPTH_LIMIT) -> None:
    """Refuse a metric depth tensor that is not floating or holds values that are no depth in metres.

    A reading is a finite depth in ``(0, limit]`` m; NaN is "no reading". Zero, negative and infinite
    values, and values above ``limit`` (raw readings or millimetres in a float tensor), raise.

    Raises:
        TypeError: ``depth`` is not floating.
        ValueError: naming ``name`` and the range of its values.
    """
    if not depth.is_floating_point():
        raise TypeError(
            f"{name}: expected float metric depth (m, NaN = no reading), got {depth.dtype} "
            "(raw Kinect readings go in as an integer tensor, raw_depth)"
        )
    if not depth.numel() or depth.device.type == "meta":
        return
    # NaN -> a valid 1 m, +-inf -> the dtype's extremes (refused below): one pass, one temporary
    lo, hi = torch.aminmax(torch.nan_to_num(depth.detach(), nan=1.0))
    if not (float(lo) > 0.0 and float(hi) <= limit):
        d = depth.detach()
        known = d[~torch.isnan(d)]
        lo, hi = torch.aminmax(known)
        raise ValueError(
            f"{name}: expected metric depth in metres, > 0 and at most {limit:g} m, NaN for no reading; "
            f"got values in [{float(lo):.6g}, {float(hi):.6g}] (raw Kinect readings go in as an integer "
            "tensor (raw_depth); a depth image's 0 is no reading: NaN; millimetres: divide by 1000)"
        )


def depth_to_raw(depth: Tensor, model: DepthModel | KinectV1 = DepthModel()) -> Tensor:
    """Raw 11-bit readings (int64) for metric depth (m): the inverse of :func:`raw_to_depth`.

    Rounds to the nearest raw step, so ``raw_to_depth(depth_to_raw(d))`` is
    within one raw step of ``d``. NaN, non-positive or out-of-range depth, and
    depth the 11-bit code cannot represent, give 2047 (the linear kind: 0, and
    codes run to 65535).
    """
    check_tensor("depth", depth)
    if not depth.is_floating_point():
        raise TypeError(f"depth: expected a floating-point tensor, got {depth.dtype}")
    m = _model(model)
    valid = torch.isfinite(depth) & (depth >= m.min_depth) & (depth <= m.max_depth)
    d = torch.where(valid, depth, torch.ones_like(depth))
    if m.kind == "tan":
        raw = (torch.atan((d + m.O) / m.K) - m.L) / m.H
    elif m.kind == "linear":
        raw = (d - m.b) / m.a
    else:
        raw = (1.0 / d - m.b) / m.a
    raw = torch.round(raw)
    if m.kind == "linear":
        valid = valid & (raw > LINEAR_INVALID) & (raw <= LINEAR_MAX)
        return torch.where(valid, raw, torch.full_like(raw, LINEAR_INVALID)).to(torch.int64)
    valid = valid & (raw >= 0) & (raw < min(RAW_INVALID, math.ceil(m.pole)))
    return torch.where(valid, raw, torch.full_like(raw, RAW_INVALID)).to(torch.int64)


def project(points: Tensor, camera: KinectV1 = KinectV1()) -> Tensor:
    """Pinhole projection of camera-frame points ``(...,3)`` (m) to pixels ``(...,2)`` as (u, v).

    Points at or behind the camera (z <= 0) and NaN points give NaN.
    """
    check_shape("points", points, ["...", 3])
    check_floating("points", points)
    camera = _camera("camera", camera)
    x, y, z = points.unbind(-1)
    front = z > 0
    z_safe = torch.where(front, z, torch.ones_like(z))
    u = camera.fx * x / z_safe + camera.cx
    v = camera.fy * y / z_safe + camera.cy
    uv = torch.stack([u, v], dim=-1)
    return torch.where(front[..., None], uv, torch.full_like(uv, float("nan")))


def backproject(depth: Tensor, camera: KinectV1 = KinectV1()) -> Tensor:
    """Organized point cloud ``(B,H,W,3)`` (camera frame, m) from metric depth ``(B,1,H,W)``.

    ``H x W`` must be the camera's ``height x width`` (``ValueError`` otherwise:
    the intrinsics of another size give wrong points). NaN depth gives NaN
    points, so invalid pixels stay marked.
    """
    check_shape("depth", depth, ["B", 1, "H", "W"], expected="(B,1,H,W)")
    if not depth.is_floating_point():
        raise TypeError(f"depth: expected metric float depth, got {depth.dtype} (use raw_to_depth first)")
    camera = _camera("camera", camera)
    _check_image_size("depth", depth, camera)
    _, _, H, W = depth.shape
    v, u = torch.meshgrid(
        torch.arange(H, dtype=depth.dtype, device=depth.device),
        torch.arange(W, dtype=depth.dtype, device=depth.device),
        indexing="ij",
    )
    # each pixel's ray (x/z, y/z, 1) times its depth: one pass that writes the (B,H,W,3) cloud, with the same
    # roundings as (u - cx) / fx * z
    ray = torch.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, torch.ones_like(u)], dim=-1)
    return depth[:, 0, :, :, None] * ray


def depth_step(depth: Tensor, model: DepthModel | KinectV1 = DepthModel()) -> Tensor:
    """Depth change (m) for one raw step at ``depth`` (m): ``|d depth / d raw|``.

    For the tan model ``H (K^2 + (d + O)^2) / K``; for the inverse model
    ``|a| d^2``; for the linear kind ``|a|`` (one unit). About 0.0031 z^2 with
    Burrus's constants (REFERENCE.md).
    """
    check_tensor("depth", depth)
    if not depth.is_floating_point():
        raise TypeError(f"depth: expected a floating-point tensor, got {depth.dtype}")
    m = _model(model)
    if m.kind == "tan":
        return m.H * (m.K**2 + (depth + m.O) ** 2) / m.K
    if m.kind == "linear":
        return torch.full_like(depth, abs(m.a))
    return abs(m.a) * depth.square()


def pixel_to_point(depth: Tensor, uv: Tensor, camera: KinectV1 = KinectV1(), window: int = 5) -> tuple[Tensor, Tensor]:
    """3-D camera-frame point of image pixels (the EEC and TC lookup), robust to holes and noise.

    The depth at a pixel is the median of the valid (finite) depths in the
    ``window x window`` neighbourhood of the nearest pixel (the lower median
    when their number is even, as ``torch.nanmedian``); the point is that
    depth back-projected through the sub-pixel ``uv``.

    Args:
        depth: ``(B,1,H,W)`` metric depth (m), NaN invalid; ``H x W`` the camera's size.
        uv: ``(B,2)`` or ``(B,K,2)`` pixel coordinates (u = column, v = row), on
            the device of ``depth``; a non-finite ``uv`` is an invalid sample.
        camera: intrinsics of the depth image.
        window: odd window side in pixels (1 = the pixel itself).

    Returns:
        ``points`` ``(B,3)`` / ``(B,K,3)`` (m, NaN where invalid) and
        ``valid`` ``(B,)`` / ``(B,K)`` bool: False when ``uv`` is NaN, outside
        the image, or its window holds no valid depth. Differentiable with
        respect to ``uv`` and the selected depth.
    """
    check_shape("depth", depth, ["B", 1, "H", "W"], expected="(B,1,H,W)")
    if not depth.is_floating_point():
        raise TypeError(f"depth: expected metric float depth, got {depth.dtype}")
    camera = _camera("camera", camera)
    _check_image_size("depth", depth, camera)
    check_tensor("uv", uv)
    check_same_device("depth", depth, uv=uv)
    if uv.dtype == torch.bool or uv.is_complex():
        raise TypeError(f"uv: expected real pixel coordinates, got {uv.dtype}")
    single = uv.dim() == 2
    if single:
        check_shape("uv", uv, [depth.shape[0], 2], expected=f"({depth.shape[0]},2) or (B,K,2)")
        uv = uv[:, None]
    check_shape("uv", uv, [depth.shape[0], None, 2], expected=f"({depth.shape[0]},2) or ({depth.shape[0]},K,2)")
    if not uv.is_floating_point():
        uv = uv.to(depth.dtype)
    if isinstance(window, bool) or not isinstance(window, int) or window < 1 or window % 2 == 0:
        raise ValueError(f"window: expected an odd int >= 1, got {window!r}")
    B, _, H, W = depth.shape
    K = uv.shape[1]
    r = window // 2
    finite_uv = torch.isfinite(uv).all(-1)
    uv_safe = torch.where(finite_uv[..., None], uv, torch.zeros_like(uv))
    ui = torch.round(uv_safe[..., 0]).to(torch.int64)
    vi = torch.round(uv_safe[..., 1]).to(torch.int64)
    inside = finite_uv & (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
    off = torch.arange(-r, r + 1, device=depth.device)
    uu = ui[..., None, None] + off[None, None, None, :]  # (B,K,1,w)
    vv = vi[..., None, None] + off[None, None, :, None]  # (B,K,w,1)
    ok = (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
    # sizes spelled out (not -1): they are ambiguous for an empty batch
    lin = (vv.clamp(0, H - 1) * W + uu.clamp(0, W - 1)).reshape(B, K, window * window)
    vals = torch.gather(depth.reshape(B, 1, H * W).expand(-1, K, -1), 2, lin)
    vals = torch.where(ok.reshape(B, K, window * window), vals, torch.full_like(vals, math.nan))
    z = torch.nanmedian(vals, dim=-1).values if vals.numel() else vals.new_full((B, K), math.nan)
    valid = inside & torch.isfinite(z)
    z = torch.where(valid, z, torch.full_like(z, math.nan))
    x = (uv_safe[..., 0] - camera.cx) / camera.fx * z
    y = (uv_safe[..., 1] - camera.cy) / camera.fy * z
    pts = torch.stack([x, y, z], dim=-1)
    if single:
        return pts[:, 0], valid[:, 0]
    return pts, valid


def register_depth(
    depth: Tensor,
    depth_camera: KinectV1 = KinectV1(),
    rgb_camera: KinectV1 | None = None,
    T_rgb_depth: Tensor | None = None,
) -> Tensor:
    """RGB-depth registration: the depth image resampled onto the RGB camera's pixel grid.

    Each valid depth pixel is back-projected, moved into the RGB camera's
    frame and projected; where several land on one RGB pixel the nearest
    wins (a z-buffer), pixels that receive none are NaN. Nearest-pixel
    splatting, so small holes appear where the views differ (as with the
    Kinect's hardware registration).

    Args:
        depth: ``(B,1,H,W)`` metric depth (m) of the depth (IR) camera, of its size.
        depth_camera: its intrinsics.
        rgb_camera: the RGB camera (default :meth:`KinectV1.rgb`); its
            ``width``/``height`` set the output size.
        T_rgb_depth: ``(4,4)`` or ``(B,4,4)`` transform from the depth
            camera's frame to the RGB camera's (default: a translation of
            ``-depth_camera.rgb_offset`` along x, the Kinect's baseline); finite,
            floating, on the device of ``depth``.

    Returns:
        ``(B,1,h,w)`` depth (m) in the RGB camera's frame and pixel grid, NaN
        where unknown. Not differentiable (a z-buffer).
    """
    check_shape("depth", depth, ["B", 1, "H", "W"], expected="(B,1,H,W)")
    if not depth.is_floating_point():
        raise TypeError(f"depth: expected metric float depth, got {depth.dtype}")
    depth_camera = _camera("depth_camera", depth_camera)
    _check_image_size("depth", depth, depth_camera, "depth_camera")
    rgb_camera = KinectV1.rgb() if rgb_camera is None else _camera("rgb_camera", rgb_camera)
    B = depth.shape[0]
    if T_rgb_depth is None:
        T_rgb_depth = torch.eye(4, dtype=depth.dtype, device=depth.device)
        T_rgb_depth[0, 3] = -depth_camera.rgb_offset
    check_shape("T_rgb_depth", T_rgb_depth, ["...", 4, 4])
    if T_rgb_depth.dim() > 3 or (T_rgb_depth.dim() == 3 and T_rgb_depth.shape[0] not in (1, B)):
        raise ValueError(f"T_rgb_depth: expected (4,4) or ({B},4,4), got {tuple(T_rgb_depth.shape)}")
    check_floating("T_rgb_depth", T_rgb_depth)
    check_same_device("depth", depth, T_rgb_depth=T_rgb_depth)
    check_finite("T_rgb_depth", T_rgb_depth)
    T = T_rgb_depth.to(depth.dtype).expand(B, 4, 4)
    pts = backproject(depth.detach(), depth_camera).reshape(B, depth.shape[-2] * depth.shape[-1], 3)
    pts = (T[:, None, :3, :3] @ pts[..., None])[..., 0] + T[:, None, :3, 3]
    uv = project(pts, rgb_camera)
    h, w = rgb_camera.height, rgb_camera.width
    ui = torch.round(uv[..., 0].nan_to_num(-1.0))
    vi = torch.round(uv[..., 1].nan_to_num(-1.0))
    z = pts[..., 2]
    ok = torch.isfinite(z) & (z > 0) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    lin = (vi.clamp(0, h - 1) * w + ui.clamp(0, w - 1)).to(torch.int64)
    lin = lin + torch.arange(B, device=depth.device)[:, None] * (h * w)
    out = torch.full((B * h * w,), math.inf, dtype=depth.dtype, device=depth.device)
    out = out.scatter_reduce(0, lin[ok], z[ok], "amin", include_self=True)
    out = torch.where(torch.isfinite(out), out, torch.full_like(out, math.nan))
    return out.view(B, 1, h, w)


def lift_pixels(uv: Tensor, z: Tensor, camera: KinectV1) -> Tensor:
    """Camera-frame points ``(N,3)`` of pixels ``uv (N,2)`` (u = column, v = row) at depth ``z (N,)`` (m).

    The pinhole inverse of :func:`project`; differentiable in ``uv`` and ``z``.
    """
    return torch.stack([(uv[:, 0] - camera.cx) / camera.fx * z, (uv[:, 1] - camera.cy) / camera.fy * z, z], -1)


def mask_points(
    mask: Tensor, depth: Tensor, camera: KinectV1, offset: tuple[int, int] = (0, 0)
) -> tuple[Tensor, Tensor, Tensor]:
    """The camera-frame points of the pixels of small masks, packed: O(pixels selected), no full-frame sort.

    Args:
        mask: ``(N,1,H,W)`` bool; the masks may cover an image window whose top-left pixel is ``offset`` (u, v).
        depth: ``(N,1,H,W)`` metric depth of the same window (m).
        camera: the depth camera's intrinsics.
        offset: ``(u, v)`` of the window's top-left pixel in the camera image.

    Returns:
        ``(points (N,P,3) float64, valid (N,P) bool, index (N,P) int64)``: ``P`` the largest pixel count of a
        mask (at least 1); ``index`` the flat pixel index in the window (0 where not valid), to gather other
        per-pixel values at the same points.
    """
    N, _, H, W = mask.shape
    n, pix = mask.reshape(N, H * W).nonzero(as_tuple=True)
    counts = torch.bincount(n, minlength=N)
    P = max(int(counts.max()) if n.numel() else 0, 1)
    start = torch.cumsum(counts, 0) - counts
    slot = torch.arange(n.numel(), device=mask.device) - start[n]
    z = depth.reshape(N, H * W)[n, pix].to(torch.float64)
    u = (pix % W).to(torch.float64) + offset[0]
    v = torch.div(pix, W, rounding_mode="floor").to(torch.float64) + offset[1]
    xyz = torch.stack([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z], -1)
    pts = torch.zeros(N, P, 3, dtype=torch.float64, device=mask.device)
    valid = torch.zeros(N, P, dtype=torch.bool, device=mask.device)
    index = torch.zeros(N, P, dtype=torch.int64, device=mask.device)
    pts[n, slot] = xyz
    valid[n, slot] = True
    index[n, slot] = pix
    return pts, valid, index
