"""The Kinect v1 sensor model: what happens between the ideal image and the delivered frames.

Every default is the value measured on real Kinect v1 / PrimeSense captures (TUM, NYU v2 raw, PCL;
``dkpos sim-realism`` measures the same figures on any captures and on the simulator, side by side).

Depth, in the order the sensor applies it:

1. **Surface dropouts** (:meth:`SensorModel.surface_dropout_probability`): a reading is lost where the
   projected speckle pattern is not recovered: on a few percent of every surface (IR-dark materials,
   speckle decorrelation; ``speckle_rate``), in blobs fixed to the surface (a solid noise field of
   ``speckle_scale_m``), and increasingly at grazing incidence, past ``grazing_start_deg``.
2. **Random depth error** in the raw (disparity) domain, ``sigma(z) = k z^2`` in depth (Khoshelham &
   Elberink, Sensors 2012), spatially correlated over ``noise_correlation_px`` (the disparity is
   found by correlating windows of the pattern, so neighbouring pixels share their error).
3. **Silhouettes** (:meth:`SensorModel.frame_effects`): the correlation window makes the nearer
   surface win at a depth jump, so foreground objects come out ``edge_widening_px`` wider in depth
   than in colour, along a ragged edge (``edge_jitter_px``); the first background pixel beyond is
   a mixed-depth pixel or lost.
4. **Projector shadow** (:meth:`SensorModel.shadow_mask`): the IR projector sits
   ``projector_baseline_m`` beside the IR camera (on its +x side), so background beside a near object
   that the camera sees but the projector does not is lost: a band on the image-left of near
   objects, ``f b (1/z_near - 1/z_far)`` pixels wide, plus ``shadow_margin_px`` where the window still
   overlaps it.
5. **Range** (``min_range_m`` to ``max_range_m``) and quantisation to 11-bit raw disparity through
   the inverse of the camera's depth model (the paper's constants by default).
6. **Image border**: a registered stream (depth warped into the colour camera, the default) has no
   depth along the border of the colour camera's wider view (``registered_border_px``); a raw stream
   lacks the IR image's last columns (``raw_border_px``).

RGB: per-channel Gaussian noise, smoothed over ``rgb_noise_correlation_px`` (demosaicing), an
optional exposure gain, then rounding to 8 bits.

Every effect has a switch, and every random draw goes through the ``generator`` passed in; the
surface dropouts are a pure function of the surface point and a seed (they stay on the surface).
Pixel sizes (widening, jitter, correlation, margin) are for 640-pixel-wide images and scale with
the camera's width.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

import torch
from torch import Tensor

from dkpos._checks import check_shape
from dkpos.config import Fraction, Length, NonNegative, Range, check_fields, check_rule
from dkpos.geometry.camera import RAW_INVALID, DepthModel, KinectV1

__all__ = ["SensorModel", "correlate_noise"]

#: Image width (pixels) the pixel-sized settings refer to (the Kinect's 640x480).
REFERENCE_WIDTH = 640

_BANK_SIZE = 1 << 22
_BANKS: dict = {}
_CDF_TABLES: dict = {}


def _gaussian_taps(sigma: float, dtype: torch.dtype, device) -> Tensor:
    """Taps of a Gaussian of std ``sigma`` (pixels), radius ``ceil(3 sigma)``, unit sum of squares
    (so that blurring white noise keeps unit variance)."""
    r = max(1, math.ceil(3.0 * sigma))
    k = torch.arange(-r, r + 1, dtype=torch.float64)
    g = torch.exp(-0.5 * (k / sigma) ** 2)
    return (g / g.square().sum().sqrt()).to(dtype=dtype, device=device)


def _helical_blur(x: Tensor, width: int, sigma: float) -> Tensor:
    """Blur rows of ``x (M,L)`` read as row-major images of ``width`` columns: a circular convolution
    with a Gaussian at lag 1 (along a row) and at lag ``width`` (down a column).

    Treating the vector as one helix (the end of a row continues into the next) makes the result
    stationary along the whole vector, so any window of ``H*width`` consecutive values is an image
    with the same 2-D correlation everywhere, whatever its offset.
    """
    g = _gaussian_taps(sigma, x.dtype, x.device)
    r = (g.numel() - 1) // 2
    y = x[:, None]
    y = torch.nn.functional.conv1d(torch.nn.functional.pad(y, (r, r), mode="circular"), g.view(1, 1, -1))
    if r * width < y.shape[-1]:
        y = torch.nn.functional.pad(y, (r * width, r * width), mode="circular")
        y = torch.nn.functional.conv1d(y, g.view(1, 1, -1), dilation=width)
    return y[:, 0]


def correlate_noise(noise: Tensor, width: int, sigma_px: float) -> Tensor:
    """White standard normals ``(M, H*width)`` (rows: row-major images) made spatially correlated, a
    Gaussian of std ``sigma_px`` pixels, each value still of unit variance (:func:`_helical_blur`);
    ``sigma_px <= 0`` returns the input."""
    if sigma_px <= 0:
        return noise
    return _helical_blur(noise, int(width), float(sigma_px))


def _normal_bank(dtype: torch.dtype, device, width: int | None = None, sigma: float = 0.0) -> Tensor:
    """A fixed ``(2^22,)`` bank of standard normals: white, or correlated as images ``width`` wide
    (Gaussian correlation of std ``sigma`` pixels; :func:`_helical_blur`)."""
    key = (dtype, str(device), width if sigma > 0 else None, round(sigma, 6))
    if key not in _BANKS:
        g = torch.Generator().manual_seed(0x5EED)
        bank = torch.randn(_BANK_SIZE, generator=g, dtype=torch.float32).to(torch.float64)
        if sigma > 0:
            bank = _helical_blur(bank[None], int(width), sigma)[0]
        _BANKS[key] = bank.to(dtype=dtype, device=device)
    return _BANKS[key]


def _speckle_cdf(dtype: torch.dtype, device) -> Tensor:
    """``(257,)`` quantiles of :func:`~dkpos.sim.texture.value_noise` (2 octaves) at random points:
    mapping the field through them gives a field with a uniform marginal on [0,1]."""
    key = (dtype, str(device))
    if key not in _CDF_TABLES:
        from dkpos.sim.texture import value_noise

        g = torch.Generator().manual_seed(20121)
        pts = torch.rand(1 << 16, 3, generator=g, dtype=torch.float64) * 64.0
        v = value_noise(pts, 1.0, 0, octaves=2)
        q = torch.quantile(v, torch.linspace(0, 1, 257, dtype=torch.float64))
        _CDF_TABLES[key] = q.to(dtype=dtype, device=device)
    return _CDF_TABLES[key]


def _shift(x: Tensor, k: int, dim: int, fill: float) -> Tensor:
    """``x`` shifted by ``k`` along ``dim`` (``y[i] = x[i - k]``), the gap filled with ``fill``."""
    if k == 0:
        return x
    n = x.shape[dim]
    out = torch.full_like(x, fill)
    if abs(k) >= n:
        return out
    if k > 0:
        out.narrow(dim, k, n - k).copy_(x.narrow(dim, 0, n - k))
    else:
        out.narrow(dim, 0, n + k).copy_(x.narrow(dim, -k, n + k))
    return out


def _min3(z: Tensor) -> Tensor:
    """Minimum of ``z (...,H,W)`` over the 3x3 window around each pixel (clipped to the image):
    separable, each direction as a minimum of neighbouring pairs and then of neighbouring pair
    minima (two passes; max_pool2d is an order of magnitude slower on CPU)."""
    out = z
    for dim in (-1, -2):
        n = out.shape[dim]
        if n == 1:
            continue
        pair = torch.minimum(out.narrow(dim, 0, n - 1), out.narrow(dim, 1, n - 1))  # min(x[i], x[i+1])
        nxt = torch.empty_like(out)
        if n > 2:
            mid = nxt.narrow(dim, 1, n - 2)
            torch.minimum(pair.narrow(dim, 0, n - 2), pair.narrow(dim, 1, n - 2), out=mid)
        nxt.narrow(dim, 0, 1).copy_(pair.narrow(dim, 0, 1))
        nxt.narrow(dim, n - 1, 1).copy_(pair.narrow(dim, n - 2, 1))
        out = nxt
    return out


@dataclass(frozen=True)
class SensorModel:
    """Switchable Kinect v1 sensor effects (defaults: a real Kinect v1 at 30 Hz, 640x480).

    Attributes:
        depth_noise: add the random depth error.
        depth_noise_coeff: k in ``sigma = k z^2`` (1/m), the per-pixel std of the depth error.
        noise_correlation_px: std (pixels) of the Gaussian spatial correlation of the depth error;
            0 gives white noise.
        range_dropout: drop readings outside ``[min_range_m, max_range_m]``; when ``False`` only what
            the 11-bit code cannot represent is lost.
        min_range_m, max_range_m: the nearest and farthest readings (m).
        speckle_dropout: lose readings in blobs on every surface.
        speckle_rate: share of a surface seen head-on that is lost.
        speckle_scale_m: lattice spacing (m) of the solid noise whose lowest values are the blobs.
        grazing_dropout: lose more readings at grazing incidence.
        grazing_start_deg: incidence (degrees from the normal) where the extra loss starts.
        grazing_exponent: the extra loss is ``((theta - start) / (90 - start)) ** exponent`` of what
            is left (all lost at 90 degrees).
        projector_shadow: lose the background the IR projector cannot light.
        projector_baseline_m: projector offset along the IR camera's +x axis (m); negative puts it on
            the -x side (shadows on the image right).
        shadow_margin_px: the lost band extends this far beyond the geometric shadow.
        edge_effects: widen foreground silhouettes and make their edge ragged, mixed or lost.
        edge_jump: a neighbour nearer by more than ``edge_jump * z`` is a foreground silhouette.
        edge_widening_px: how far (pixels) foreground readings spread over the background.
        edge_jitter_px: std (pixels) of the spread along the edge (a smooth random field).
        mixed_pixel_prob: probability that the first background pixel past the spread reads a
            depth halfway between the two surfaces.
        edge_dropout_prob: probability that it is lost instead.
        registered_border_px: readings lost along the (left, right, top, bottom) image border of a
            registered stream (``rgb_offset`` off), where the depth warped into the colour camera's
            wider view has nothing (TUM and PCL captures: 14-26 / 33 / 14-20 / 13-17 px).
        raw_border_px: the same for a raw, unregistered stream (``rgb_offset`` on): the IR image's
            last 8 columns carry no disparity (NYU v2 raw, libfreenect).
        rgb_noise: add RGB noise.
        rgb_noise_std: per-channel (R, G, B) standard deviation, in [0,1] intensity units (1/255 =
            one gray level).
        rgb_noise_correlation_px: std (pixels) of the spatial correlation of the RGB noise.
        rgb_gain: exposure: the rendered intensity is multiplied by it before the noise (real
            captures are exposed 0.45-0.8x as brightly as the simulator's scenes at 1.0).
        rgb_offset: render the RGB image from the RGB camera, ``camera.rgb_offset`` metres along the
            depth camera's x axis (unregistered streams); ``False`` gives registered RGB-D.
        fast_noise: draw per-frame Gaussian noise as a randomly offset window into a fixed bank of
            2^22 standard normals (one copy instead of a fresh ``randn`` per pixel: 5-10x cheaper);
            values at one pixel are independent across frames and channels unless two offsets
            coincide. ``False`` draws every value fresh from the generator.
    """

    depth_noise: bool = True
    depth_noise_coeff: NonNegative = 1.425e-3
    noise_correlation_px: NonNegative = 1.5
    range_dropout: bool = True
    min_range_m: NonNegative = 0.5
    max_range_m: Annotated[float, Range(gt=0)] = 8.0
    speckle_dropout: bool = True
    speckle_rate: Fraction = 0.01
    speckle_scale_m: Annotated[float, Range(gt=0)] = 0.04
    grazing_dropout: bool = True
    grazing_start_deg: Annotated[float, Range(ge=0, lt=90)] = 70.0
    grazing_exponent: Annotated[float, Range(gt=0)] = 4.0
    projector_shadow: bool = True
    projector_baseline_m: Annotated[float, Range(ge=-1, le=1)] = 0.075
    shadow_margin_px: NonNegative = 2.0
    edge_effects: bool = True
    edge_jump: NonNegative = 0.04
    edge_widening_px: NonNegative = 1.0
    edge_jitter_px: NonNegative = 0.5
    mixed_pixel_prob: Fraction = 0.1
    edge_dropout_prob: Fraction = 0.25
    registered_border_px: Annotated[tuple[int, int, int, int], Range(ge=0, le=320), Length(4)] = (14, 33, 14, 13)
    raw_border_px: Annotated[tuple[int, int, int, int], Range(ge=0, le=320), Length(4)] = (0, 8, 0, 0)
    rgb_noise: bool = True
    rgb_noise_std: Annotated[tuple[float, float, float], Range(ge=0, le=1), Length(3)] = (
        0.7 / 255.0,
        1.0 / 255.0,
        1.05 / 255.0,
    )
    rgb_noise_correlation_px: NonNegative = 0.8
    rgb_gain: Annotated[float, Range(gt=0, le=4)] = 1.0
    rgb_offset: bool = False
    fast_noise: bool = True

    def __post_init__(self) -> None:
        check_fields(self)
        check_rule(self, self.min_range_m < self.max_range_m, ("min_range_m", "max_range_m"), "min < max")
        check_rule(
            self,
            self.mixed_pixel_prob + self.edge_dropout_prob <= 1.0,
            ("mixed_pixel_prob", "edge_dropout_prob"),
            "mixed_pixel_prob + edge_dropout_prob <= 1",
        )

    @staticmethod
    def ideal() -> SensorModel:
        """Every effect off: exact depth (only the unavoidable 11-bit quantisation) and clean RGB."""
        return SensorModel(
            depth_noise=False,
            range_dropout=False,
            speckle_dropout=False,
            grazing_dropout=False,
            projector_shadow=False,
            edge_effects=False,
            registered_border_px=(0, 0, 0, 0),
            raw_border_px=(0, 0, 0, 0),
            rgb_noise=False,
        )

    # ------------------------------------------------------------------ random fields

    def standard_normal(
        self,
        shape: tuple[int, ...],
        generator: torch.Generator | None,
        dtype: torch.dtype,
        device,
        sigma_px: float = 0.0,
    ) -> Tensor:
        """``N(0,1)`` samples of ``shape`` (first dimension: frames), fresh or from the bank (``fast_noise``).

        With ``sigma_px > 0`` the last two dimensions are images ``(H,W)`` and the samples are
        correlated over them (Gaussian, std ``sigma_px`` pixels), each still of unit variance.
        """
        per = math.prod(shape[1:]) if len(shape) > 1 else 1
        width = shape[-1] if sigma_px > 0 else None
        if sigma_px > 0 and len(shape) < 3:
            raise ValueError(f"shape: correlated noise needs (N,...,H,W), got {tuple(shape)}")
        if not self.fast_noise or per > _BANK_SIZE // 2 or len(shape) < 1:
            x = torch.randn(shape, generator=generator, dtype=dtype, device=device)
            if sigma_px > 0:
                H, W = shape[-2:]
                x = _helical_blur(x.reshape(-1, H * W), W, sigma_px).reshape(shape)
            return x
        bank = _normal_bank(dtype, device, width, sigma_px)
        offsets = torch.randint(0, _BANK_SIZE - per, (shape[0],), generator=generator).to(device)
        return bank.unfold(0, per, 1).index_select(0, offsets).reshape(shape)  # a fresh copy

    def standard_normal_at(
        self,
        shape: tuple[int, ...],
        index: Tensor,
        generator: torch.Generator | None,
        dtype: torch.dtype,
        device,
        sigma_px: float = 0.0,
    ) -> Tensor:
        """The values at flat indices ``index`` of one draw of :meth:`standard_normal` ``(shape, ...)``:
        from the bank, only those values are read (the whole field is never materialised)."""
        per = math.prod(shape[1:])
        if not self.fast_noise or per > _BANK_SIZE // 2:
            return self.standard_normal(shape, generator, dtype, device, sigma_px).reshape(-1)[index]
        bank = _normal_bank(dtype, device, shape[-1] if sigma_px > 0 else None, sigma_px)
        offsets = torch.randint(0, _BANK_SIZE - per, (shape[0],), generator=generator).to(device)
        return bank[offsets[index // per] + index % per]

    def speckle_field(self, points: Tensor, seed: Tensor | int = 0) -> Tensor:
        """``(...)`` values in [0,1] with a uniform marginal, smooth over ``speckle_scale_m``, at
        surface points ``(...,3)`` (m): a reading is lost where the field is below
        :meth:`surface_dropout_probability`, so the holes are blobs fixed to the surface."""
        from dkpos.sim.texture import value_noise

        v = value_noise(points, self.speckle_scale_m, seed, octaves=2)
        q = _speckle_cdf(v.dtype, v.device)
        i = torch.bucketize(v.contiguous(), q[1:-1])
        lo, hi = q[i], q[i + 1]
        frac = ((v - lo) / (hi - lo).clamp(min=1e-12)).clamp(0.0, 1.0)
        return (i.to(v.dtype) + frac) / (q.numel() - 1)

    def surface_dropout_probability(self, cos_incidence: Tensor | None, like: Tensor) -> Tensor:
        """Probability (``like``'s shape and dtype) that a surface reading is lost: ``speckle_rate``
        head-on, rising past ``grazing_start_deg`` to 1 at 90 degrees (``cos_incidence``: cosine
        between the surface normal and the ray, ``None``: head-on)."""
        p = torch.full_like(like, self.speckle_rate if self.speckle_dropout else 0.0)
        if self.grazing_dropout and cos_incidence is not None:
            theta = torch.rad2deg(torch.acos(cos_incidence.abs().clamp(max=1.0))).to(like.dtype)
            s = ((theta - self.grazing_start_deg) / (90.0 - self.grazing_start_deg)).clamp(0.0, 1.0)
            p = p + (1.0 - p) * s**self.grazing_exponent
        return p

    # ------------------------------------------------------------------ per pixel

    def depth_sigma(self, z: Tensor) -> Tensor:
        """Standard deviation (m) of the random depth error at depth ``z`` (m): ``k z^2``."""
        return self.depth_noise_coeff * z * z

    def raw_parameters(
        self,
        depth: Tensor,
        model: DepthModel,
        cos_incidence: Tensor | None = None,
        speckle: Tensor | None = None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Per-pixel quantisation inputs for true depth ``depth`` (m, any shape; NaN/inf = no surface).

        The random error is applied in the raw (disparity) domain, where the Kinect measures:
        ``raw = round(raw_c(z) + sigma_raw(z) n)``, ``n ~ N(0,1)``, with ``raw_c`` the continuous
        inverse of the depth model and ``sigma_raw(z) = k z^2 / |dz/draw|``, so that the depth error
        has the configured standard deviation ``k z^2`` (to first order in ``sigma / z``; for the
        paper's model ``sigma_raw`` is about 0.5 raw steps at every distance, the disparity noise
        the literature reports).

        Args:
            cos_incidence: cosine between the surface normal and the ray (``depth``'s shape), or
                ``None`` (head-on).
            speckle: :meth:`speckle_field` at the surface points, or ``None`` (no surface dropouts).

        Returns:
            ``raw_c`` (float), ``sigma_raw`` (float, zeros when the noise is off) and ``ok`` (bool:
            a reading exists: surface present, in range when ``range_dropout``, not lost to a
            surface dropout), all of ``depth``'s shape.
        """
        ok = self._in_range(depth)
        d = torch.where(ok, depth, torch.ones_like(depth))
        raw_c, dz_draw = self._continuous_raw(d, model)
        if self.depth_noise and self.depth_noise_coeff > 0:
            sigma = self.depth_sigma(d) / dz_draw
        else:
            sigma = torch.zeros_like(d)
        if speckle is not None and (self.speckle_dropout or self.grazing_dropout):
            ok = ok & (speckle >= self.surface_dropout_probability(cos_incidence, d))
        return raw_c, sigma, ok

    def _in_range(self, depth: Tensor) -> Tensor:
        """bool: a surface is there and, with ``range_dropout``, within the sensor's range."""
        ok = torch.isfinite(depth)
        if self.range_dropout:
            ok = ok & (depth >= self.min_range_m) & (depth <= self.max_range_m)
        return ok

    @staticmethod
    def _continuous_raw(d: Tensor, model: DepthModel) -> tuple[Tensor, Tensor]:
        """The continuous raw value of depth ``d`` (m, finite) under ``model`` and ``|dz/draw|`` there."""
        m = model
        if m.kind == "tan":
            return (torch.atan((d + m.O) / m.K) - m.L) / m.H, m.K * m.H * (1.0 + ((d + m.O) / m.K) ** 2)
        if m.kind == "linear":
            return (d - m.b) / m.a, torch.full_like(d, abs(m.a))
        return (1.0 / d - m.b) / m.a, abs(m.a) * d * d

    def to_raw(self, x: Tensor, ok: Tensor, model: DepthModel) -> Tensor:
        """int64 readings from noisy continuous raw values ``x``: rounded where ``ok`` and the
        11-bit code exists (``0 <= raw < min(2047, pole)``), else 2047."""
        raw = torch.round(x)
        top = min(RAW_INVALID, math.ceil(model.pole))
        ok = ok & (raw >= 0) & (raw < top)
        return torch.where(ok, raw, torch.full_like(raw, RAW_INVALID)).to(torch.int64)

    # ------------------------------------------------------------------ per frame

    def _scale(self, camera: KinectV1) -> float:
        return camera.width / REFERENCE_WIDTH

    def depth_noise_field(
        self, shape: tuple[int, int, int], generator: torch.Generator | None, dtype: torch.dtype, device, camera
    ) -> Tensor:
        """``(N,H,W)`` unit-variance depth-error field, correlated over ``noise_correlation_px``."""
        return self.standard_normal(shape, generator, dtype, device, self.noise_correlation_px * self._scale(camera))

    def shadow_mask(self, z: Tensor, camera: KinectV1) -> Tensor:
        """``(N,H,W)`` bool: the readings lost to the projector's shadow (all ``False`` when off).

        A surface point at pixel ``u`` and depth ``z`` appears in the projector (``b`` along +x, the
        same focal length) at ``u_p = u - f b / z``. Along a row (the epipolar line) the projector
        sees the points in order of ``u_p``; a point with some point to its right at a smaller
        ``u_p`` is hidden from the projector by it, which is exactly the band of width
        ``f b (1/z_near - 1/z_far)`` on the image-left of a near object. The band is then extended
        by ``shadow_margin_px`` away from the object.

        Args:
            z: ``(N,H,W)`` true depth (m), ``inf`` where there is no surface.
        """
        check_shape("z", z, ["N", "H", "W"], expected="(N,H,W)")
        return self._shadow(z, camera) & (z < math.inf)

    def _shadow(self, z: Tensor, camera: KinectV1) -> Tensor:
        """:meth:`shadow_mask`, possibly also ``True`` where there is no surface (cheaper, for callers
        whose readings are already lost there)."""
        if not self.projector_shadow or self.projector_baseline_m == 0:
            return torch.zeros(z.shape, dtype=torch.bool, device=z.device)
        flip = self.projector_baseline_m < 0
        zz = z.flip(-1) if flip else z
        W = z.shape[-1]
        fb = camera.fx * abs(self.projector_baseline_m)
        # only points within f b / z_min pixels to the right can hide a point from the projector, so
        # the running minimum over u' in (u, u + L] is enough: log2(L) doubling steps, ping-ponging
        # between two buffers (a full cummin scan along the row is 5x slower on CPU)
        z_min = float(zz.min()) if zz.numel() else math.inf  # inf = no surface, never the minimum of one
        if not math.isfinite(z_min) or W < 2:
            return torch.zeros(z.shape, dtype=torch.bool, device=z.device)
        reach = min(fb / max(z_min, 1e-3), W)
        up = ((-fb) / zz).add_(torch.arange(W, dtype=z.dtype, device=z.device))
        right = torch.empty_like(up)  # min over (u, u + 1]
        right[..., : W - 1] = up[..., 1:]
        right[..., W - 1] = math.inf
        other = torch.empty_like(right)
        span = 1
        while span < reach:
            torch.minimum(right[..., : W - span], right[..., span:], out=other[..., : W - span])
            other[..., W - span :] = right[..., W - span :]
            right, other = other, right  # min over (u, u + 2 span]
            span *= 2
        shadow = up > right
        margin = min(W - 1, round(self.shadow_margin_px * self._scale(camera)))
        if margin > 0:
            grown = shadow.clone()
            for k in range(1, margin + 1):
                grown[..., : W - k] |= shadow[..., k:]
            shadow = grown
        return shadow.flip(-1) if flip else shadow

    def frame_effects(
        self,
        x: Tensor,
        ok: Tensor,
        z: Tensor,
        camera: KinectV1,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Silhouette effects and the projector shadow on whole frames.

        Args:
            x: ``(N,H,W)`` noisy continuous raw values (:meth:`raw_parameters` plus noise).
            ok: ``(N,H,W)`` bool, a reading exists.
            z: ``(N,H,W)`` true depth (m), ``inf`` where there is no surface.
            camera: the depth camera (focal length, image width).

        Returns:
            ``(x, ok)``: at a foreground silhouette the background pixels within the (jittered)
            widening read the foreground's value, the next one is mixed or lost with the configured
            probabilities; the projector shadow and the border band are lost. The inputs ``x`` and
            ``ok`` are changed in place (frame-sized copies saved per call): use the returned ones.
        """
        for name, t in (("x", x), ("ok", ok)):
            check_shape(name, t, list(z.shape))
        if self.edge_effects:
            x, ok = self._silhouettes(x, ok, z, camera, generator)
        ok = ok & ~self._shadow(z, camera) if self.projector_shadow else ok.clone()
        return x, self._clear_border(ok, camera)

    def _clear_border(self, ok: Tensor, camera: KinectV1) -> Tensor:
        """``ok`` (a fresh tensor, changed in place) with the stream's border band lost."""
        left, right, top, bottom = (
            min(n, round(px * self._scale(camera)))
            for px, n in zip(
                self.raw_border_px if self.rgb_offset else self.registered_border_px,
                (ok.shape[-1], ok.shape[-1], ok.shape[-2], ok.shape[-2]),
            )
        )
        if left or right or top or bottom:
            ok[..., :, :left] = False
            ok[..., :, ok.shape[-1] - right :] = False
            ok[..., :top, :] = False
            ok[..., ok.shape[-2] - bottom :, :] = False
        return ok

    def _silhouettes(
        self, x: Tensor, ok: Tensor, z: Tensor, camera: KinectV1, generator: torch.Generator | None
    ) -> tuple[Tensor, Tensor]:
        scale = self._scale(camera)
        widen = self.edge_widening_px * scale
        jitter = self.edge_jitter_px * scale
        R = max(1, min(6, math.floor(widen + 2.5 * jitter) + 1))
        keep = 1.0 - self.edge_jump
        # nearest[k-1]: the nearest depth within Chebyshev distance k (a 3x3 minimum applied k times)
        nearest = [_min3(z)]
        for _ in range(R - 1):
            nearest.append(_min3(nearest[-1]))
        cand = nearest[-1] < z * keep  # background with a foreground pixel within R
        n, v, u = cand.nonzero(as_tuple=True)
        if n.numel() == 0:
            return x, ok
        N, H, W = z.shape
        pix = (n * H + v) * W + u
        zc = z.reshape(-1)[pix]
        near = torch.stack([t.reshape(-1)[pix] for t in nearest], 1)  # (M,R), decreasing in k
        fg = near < (zc * keep)[:, None]
        d = (R + 1 - fg.sum(1)).to(z.dtype)  # distance to the nearest foreground pixel, 1..R
        z_fg = near.gather(1, (d.long() - 1)[:, None])[:, 0]
        if jitter > 0:
            xi = self.standard_normal_at((N, H, W), pix, generator, z.dtype, z.device, max(1.0, 2.0 * scale))
            reach = widen + jitter * xi
        else:
            reach = torch.full_like(d, widen)
        spread = d <= reach
        edge = ~spread & (d <= reach + 1.0)
        # a spread pixel reads the foreground's disparity with its own noise: x - raw_c(own) + raw_c(fg)
        xf, okf = x.reshape(-1), ok.reshape(-1)
        x_pix, ok_pix = xf[pix], okf[pix]
        model = camera.depth
        # x holds raw_c of the true depth where a surface is in range, of 1 m elsewhere (raw_parameters)
        in_range = self._in_range(zc)
        own = self._continuous_raw(torch.where(in_range, zc, torch.ones_like(zc)), model)[0]
        ok_fg = self._in_range(z_fg)
        fg_raw = self._continuous_raw(torch.where(ok_fg, z_fg, torch.ones_like(z_fg)), model)[0]
        roll = torch.rand(pix.shape, generator=generator, dtype=torch.float32).to(z.device)
        mixed = edge & ok_pix & ok_fg & (roll < self.mixed_pixel_prob)
        lost = edge & ~mixed & (roll >= 1.0 - self.edge_dropout_prob)
        shift = torch.where(spread, fg_raw - own, torch.where(mixed, 0.5 * (fg_raw - own), torch.zeros_like(own)))
        xf[pix] = x_pix + shift
        okf[pix] = torch.where(spread, ok_fg, ok_pix & ~lost)
        return x, ok

    def raw_depth(
        self,
        depth: Tensor,
        camera: KinectV1,
        cos_incidence: Tensor | None = None,
        generator: torch.Generator | None = None,
        seed: int = 0,
    ) -> Tensor:
        """Raw 11-bit readings ``(B,1,H,W)`` int64 (2047 = none) from true depth ``(B,1,H,W)`` (m).

        All effects together, as the renderer applies them: surface dropouts (the speckle field
        at the back-projected points, seeded by ``seed``), the correlated random error, silhouettes,
        the projector shadow, range and quantisation. With :meth:`ideal` this equals
        :func:`~dkpos.geometry.camera.depth_to_raw` wherever the code exists.

        Args:
            cos_incidence: ``(B,1,H,W)`` cosine between the surface normal and the ray, or ``None``.
        """
        check_shape("depth", depth, ["B", 1, "H", "W"], expected="(B,1,H,W)")
        if not isinstance(camera, KinectV1):
            raise TypeError(f"camera: expected a KinectV1, got {type(camera).__name__}")
        B, _, H, W = depth.shape
        speckle = None
        if self.speckle_dropout or self.grazing_dropout:
            vv, uu = torch.meshgrid(
                torch.arange(H, dtype=depth.dtype, device=depth.device),
                torch.arange(W, dtype=depth.dtype, device=depth.device),
                indexing="ij",
            )
            zf = torch.where(torch.isfinite(depth), depth, torch.zeros_like(depth))[:, 0]
            pts = torch.stack([(uu - camera.cx) / camera.fx * zf, (vv - camera.cy) / camera.fy * zf, zf], -1)
            speckle = self.speckle_field(pts, seed)[:, None]
        raw_c, sigma, ok = self.raw_parameters(depth, camera.depth, cos_incidence, speckle)
        x = raw_c[:, 0]
        if self.depth_noise and self.depth_noise_coeff > 0:
            x = x + sigma[:, 0] * self.depth_noise_field((B, H, W), generator, depth.dtype, depth.device, camera)
        z = torch.where(torch.isfinite(depth), depth, torch.full_like(depth, math.inf))[:, 0]
        x, okf = self.frame_effects(x, ok[:, 0], z, camera, generator)
        return self.to_raw(x, okf, camera.depth)[:, None]

    # ------------------------------------------------------------------ RGB

    def rgb_scale(self, dtype: torch.dtype, device) -> Tensor:
        """``(3,)`` per-channel noise std in ``255 * rgb`` units (zeros when the noise is off)."""
        s = torch.tensor(self.rgb_noise_std, dtype=dtype, device=device) * 255.0
        return s if self.rgb_noise else torch.zeros_like(s)

    def rgb(self, image: Tensor, generator: torch.Generator | None = None, camera: KinectV1 | None = None) -> Tensor:
        """uint8 RGB ``(N,3,H,W)`` from a float image in [0,1] (gain, then noise when enabled, then
        rounding); ``camera`` sets the pixel scale of the noise correlation (default: 640 wide)."""
        check_shape("image", image, ["N", 3, "H", "W"], expected="(N,3,H,W)")
        return self.rgb_from_scaled(image * (255.0 * self.rgb_gain) + 0.5, generator, camera)

    def rgb_from_scaled(
        self, scaled: Tensor, generator: torch.Generator | None = None, camera: KinectV1 | None = None
    ) -> Tensor:
        """uint8 RGB ``(N,3,H,W)`` from ``gain * image * 255 + 0.5`` (the renderer keeps its layers in
        this form)."""
        scale = self.rgb_scale(scaled.dtype, scaled.device)
        if bool((scale > 0).any()):
            px = self.rgb_noise_correlation_px * (self._scale(camera) if camera is not None else 1.0)
            x = self.standard_normal(tuple(scaled.shape), generator, scaled.dtype, scaled.device, px)
            x.mul_(scale[:, None, None]).add_(scaled)  # the samples are a fresh copy: in place is safe
        else:
            x = scaled.clone()
        return x.clamp_(0.0, 255.0).to(torch.uint8)
