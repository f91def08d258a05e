"""The Kinect v1 sensor model: what happens between the ideal image and the delivered frames.

Depth (paper, "Point cloud acquisition"; Khoshelham & Elberink, Sensors 2012):

1. random depth error, Gaussian with standard deviation ``sigma(z) = k z^2`` (k = 1.425e-3 / m:
   1.4 mm at 1 m, 3.6 cm at 5 m), independent per pixel and frame;
2. missing readings (raw 2047) at depth discontinuities (the far side of a jump to an 8-neighbour, where the
   projector's pattern is shadowed; each such pixel dropped with a probability), at grazing
   incidence (surface seen at more than ``grazing_angle_deg`` from its normal) and out of the
   sensor's range;
3. quantisation to 11-bit raw disparity through the inverse of the camera's depth model
   (as :func:`dkpos.geometry.camera.depth_to_raw`, the paper's constants by default); the random
   error of 1. is drawn in this raw domain (see :meth:`SensorModel.raw_parameters`).

RGB: additive Gaussian noise per channel, then rounding to 8 bits.

Every effect has a switch, and every random draw goes through the ``generator`` passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Annotated

import torch
from torch import Tensor

from dkpos._checks import check_shape
from dkpos.config import Fraction, NonNegative, Range, check_fields
from dkpos.geometry.camera import RAW_INVALID, DepthModel

__all__ = ["SensorModel"]

_BANK_SIZE = 1 << 22
_BANKS: dict = {}


def _normal_bank(dtype: torch.dtype, device) -> Tensor:
    key = (dtype, str(device))
    if key not in _BANKS:
        g = torch.Generator().manual_seed(0x5EED)
        _BANKS[key] = torch.randn(_BANK_SIZE, generator=g, dtype=torch.float32).to(dtype=dtype, device=device)
    return _BANKS[key]


@dataclass(frozen=True)
class SensorModel:
    """Switchable Kinect v1 sensor effects (defaults: a real Kinect v1 at 30 Hz, 640x480).

    Attributes:
        depth_noise: add the random depth error.
        depth_noise_coeff: k in ``sigma = k z^2`` (1/m); Khoshelham & Elberink 2012.
        edge_dropout: drop readings at depth discontinuities.
        edge_jump: an 8-neighbour nearer by more than ``edge_jump * z`` marks a discontinuity (relative).
        edge_dropout_prob: probability that a discontinuity pixel is dropped (ragged Kinect edges).
        grazing_dropout: drop readings at grazing incidence.
        grazing_angle_deg: incidence angle (degrees from the normal) past which a reading is lost.
        range_dropout: drop readings outside the depth model's ``[min_depth, max_depth]``; when
            ``False`` only what the 11-bit code cannot represent is lost.
        rgb_noise: add RGB noise.
        rgb_noise_std: its standard deviation, in [0,1] intensity units (1/255 = one gray level).
        rgb_offset: render the RGB image from the RGB camera, ``camera.rgb_offset`` metres along the
            depth camera's x axis (unregistered streams); ``False`` gives registered RGB-D.
        fast_noise: draw per-frame Gaussian noise as a randomly offset window into a fixed bank of
            2^22 standard normals (one copy instead of a fresh ``randn`` per pixel: 5-10x cheaper);
            values at one pixel are independent across frames and channels unless two offsets
            coincide. ``False`` draws every value fresh from the generator.
    """

    depth_noise: bool = True
    depth_noise_coeff: NonNegative = 1.425e-3
    edge_dropout: bool = True
    edge_jump: NonNegative = 0.04
    edge_dropout_prob: Fraction = 0.6
    grazing_dropout: bool = True
    grazing_angle_deg: Annotated[float, Range(gt=0, le=90)] = 80.0
    range_dropout: bool = True
    rgb_noise: bool = True
    rgb_noise_std: Annotated[float, Range(ge=0, le=1)] = 1.0 / 255.0
    rgb_offset: bool = False
    fast_noise: bool = True

    def __post_init__(self) -> None:
        check_fields(self)

    def standard_normal(
        self, shape: tuple[int, ...], generator: torch.Generator | None, dtype: torch.dtype, device
    ) -> Tensor:
        """``N(0,1)`` samples of ``shape`` (first dimension: frames), fresh or from the bank (``fast_noise``)."""
        per = math.prod(shape[1:]) if len(shape) > 1 else 1
        if not self.fast_noise or per > _BANK_SIZE // 2 or len(shape) < 1:
            return torch.randn(shape, generator=generator, dtype=dtype, device=device)
        bank = _normal_bank(dtype, device)
        offsets = torch.randint(0, _BANK_SIZE - per, (shape[0],), generator=generator).to(device)
        return bank.unfold(0, per, 1).index_select(0, offsets).reshape(shape)  # a fresh copy

    @staticmethod
    def ideal() -> SensorModel:
        """Every effect off: exact depth (only the unavoidable 11-bit quantisation) and clean RGB."""
        return SensorModel(
            depth_noise=False, edge_dropout=False, grazing_dropout=False, range_dropout=False, rgb_noise=False
        )

    def depth_sigma(self, z: Tensor) -> Tensor:
        """Standard deviation (m) of the random depth error at depth ``z`` (m): ``k z^2``."""
        return self.depth_noise_coeff * z * z

    def noisy_depth(self, depth: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """``depth`` (m, any shape, NaN = no surface) plus a metric error ``N(0, (k z^2)^2)`` (when enabled).

        The law itself; the renderer applies it in the raw domain (:meth:`raw_parameters`).
        """
        if not self.depth_noise or self.depth_noise_coeff == 0:
            return depth
        n = torch.randn(depth.shape, generator=generator, dtype=depth.dtype, device=depth.device)
        return depth + self.depth_sigma(depth) * n

    def dropout_mask(
        self, depth: Tensor, cos_incidence: Tensor | None = None, generator: torch.Generator | None = None
    ) -> Tensor:
        """``(B,1,H,W)`` bool, ``True`` where the reading is lost (edges, grazing incidence).

        Args:
            depth: true depth ``(B,1,H,W)`` (m), NaN where there is no surface.
            cos_incidence: ``(B,1,H,W)`` cosine between the surface normal and the ray, or ``None``.
        """
        check_shape("depth", depth, ["B", 1, "H", "W"], expected="(B,1,H,W)")
        lost = torch.isnan(depth)
        z = torch.where(lost, torch.full_like(depth, float("inf")), depth)
        lost = lost | self.edge_mask(z, generator)
        if self.grazing_dropout and cos_incidence is not None:
            check_shape("cos_incidence", cos_incidence, list(depth.shape))
            lost = lost | (cos_incidence.abs() < math.cos(math.radians(self.grazing_angle_deg)))
        return lost

    def edge_candidates(self, z: Tensor) -> Tensor:
        """``(B,1,H,W)`` bool: the far side of a depth jump (some 8-neighbour nearer by more than
        ``edge_jump * z``); all ``False`` when edge dropout is off.

        Args:
            z: ``(B,1,H,W)`` true depth (m), ``inf`` where there is no surface.
        """
        if not self.edge_dropout or self.edge_dropout_prob == 0:
            return torch.zeros(z.shape, dtype=torch.bool, device=z.device)
        nearest = -torch.nn.functional.max_pool2d(-z, 3, stride=1, padding=1)
        return (z - nearest) > self.edge_jump * z

    def thin_edges(self, edge: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """Keep each ``True`` of ``edge`` (any shape, bool) with probability ``edge_dropout_prob``."""
        if self.edge_dropout_prob >= 1:
            return edge
        flat = edge.reshape(-1)
        idx = flat.nonzero().squeeze(1)
        u = torch.rand(idx.shape, generator=generator, dtype=torch.float32, device=edge.device)
        out = torch.zeros_like(flat)
        out[idx[u < self.edge_dropout_prob]] = True
        return out.reshape(edge.shape)

    def edge_mask(self, z: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """``(B,1,H,W)`` bool: readings lost at depth discontinuities (all ``False`` when disabled):
        :meth:`edge_candidates` thinned by :meth:`thin_edges`.

        Args:
            z: ``(B,1,H,W)`` true depth (m), ``inf`` where there is no surface.
        """
        return self.thin_edges(self.edge_candidates(z), generator)

    def depth_model(self, model: DepthModel) -> DepthModel:
        """The depth model used for quantisation (range limits lifted when ``range_dropout`` is off)."""
        if self.range_dropout:
            return model
        return replace(model, min_depth=0.0, max_depth=float("inf"))

    def raw_parameters(
        self, depth: Tensor, model: DepthModel, cos_incidence: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Per-pixel quantisation inputs for true depth ``depth`` (m, any shape; NaN/inf = no surface).

        The random error is applied in the raw (disparity) domain, where the Kinect measures:
        ``raw = round(raw_c(z) + sigma_raw(z) n)``, ``n ~ N(0,1)``, with ``raw_c`` the continuous
        inverse of the depth model and ``sigma_raw(z) = k z^2 / |dz/draw|``, so that the depth error
        has the configured standard deviation ``k z^2`` (to first order in ``sigma / z``; for the
        paper's model ``sigma_raw`` is about 0.5 raw steps at every distance, the disparity noise
        the literature reports).

        Returns:
            ``raw_c`` (float), ``sigma_raw`` (float, zeros when the noise is off) and ``ok`` (bool:
            a reading exists: surface present, in range when ``range_dropout``, not grazing when
            ``grazing_dropout``), all of ``depth``'s shape.
        """
        m = self.depth_model(model)
        ok = torch.isfinite(depth) & (depth >= m.min_depth) & (depth <= m.max_depth)
        d = torch.where(ok, depth, torch.ones_like(depth))
        if m.kind == "tan":
            raw_c = (torch.atan((d + m.O) / m.K) - m.L) / m.H
            dz_draw = m.K * m.H * (1.0 + ((d + m.O) / m.K) ** 2)
        else:
            raw_c = (1.0 / d - m.b) / m.a
            dz_draw = abs(m.a) * d * d
        if self.depth_noise and self.depth_noise_coeff > 0:
            sigma = self.depth_sigma(d) / dz_draw
        else:
            sigma = torch.zeros_like(d)
        if self.grazing_dropout and cos_incidence is not None:
            ok = ok & (cos_incidence.abs() >= math.cos(math.radians(self.grazing_angle_deg)))
        return raw_c, sigma, ok

    def quantize(
        self, raw_c: Tensor, sigma_raw: Tensor, ok: Tensor, model: DepthModel, generator: torch.Generator | None = None
    ) -> Tensor:
        """int64 raw readings: ``round(raw_c + sigma_raw n)`` where ``ok`` and the code exists, else 2047."""
        x = raw_c
        if self.depth_noise and self.depth_noise_coeff > 0:
            n = self.standard_normal(tuple(raw_c.shape), generator, raw_c.dtype, raw_c.device)
            x = raw_c + sigma_raw * n
        return self.to_raw(x, ok, model)

    def to_raw(self, x: Tensor, ok: Tensor, model: DepthModel) -> Tensor:
        """int64 readings from noisy continuous raw values ``x``: rounded where ``ok`` and the
        11-bit code exists (``0 <= raw < min(2047, pole)``), else 2047."""
        raw = torch.round(x)
        top = min(RAW_INVALID, math.ceil(self.depth_model(model).pole))
        ok = ok & (raw >= 0) & (raw < top)
        return torch.where(ok, raw, torch.full_like(raw, RAW_INVALID)).to(torch.int64)

    def raw_depth(
        self,
        depth: Tensor,
        model: DepthModel,
        cos_incidence: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """Raw 11-bit readings ``(B,1,H,W)`` int64 (2047 = none) from true depth ``(B,1,H,W)`` (m).

        All effects together: edge and grazing dropout, the random error, range and quantisation.
        With the noise off this equals :func:`~dkpos.geometry.camera.depth_to_raw` on the kept pixels.
        """
        lost = self.dropout_mask(depth, None, generator)
        raw_c, sigma, ok = self.raw_parameters(depth, model, cos_incidence)
        return self.quantize(raw_c, sigma, ok & ~lost, model, generator)

    def rgb(self, image: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """uint8 RGB ``(...)`` from a float image in [0,1] (noise added when enabled, then rounded)."""
        return self.rgb_from_scaled(image * 255.0 + 0.5, generator)

    def rgb_from_scaled(self, scaled: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """uint8 RGB from ``image * 255 + 0.5`` (the renderer keeps its layers in this form)."""
        if self.rgb_noise and self.rgb_noise_std > 0:
            x = self.standard_normal(tuple(scaled.shape), generator, scaled.dtype, scaled.device)
            x.mul_(255.0 * self.rgb_noise_std).add_(scaled)  # the samples are a fresh copy: in place is safe
        else:
            x = scaled.clone()
        return x.clamp_(0.0, 255.0).to(torch.uint8)
