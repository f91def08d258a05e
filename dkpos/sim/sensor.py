"""The Kinect v1 sensor model: what happens between the ideal image and the delivered frames.

Depth (paper, "Point cloud acquisition"; Khoshelham & Elberink, Sensors 2012):

1. random depth error, Gaussian with standard deviation ``sigma(z) = k z^2`` (k = 1.425e-3 / m:
   1.4 mm at 1 m, 3.6 cm at 5 m), independent per pixel and frame;
2. missing readings (raw 2047) at depth discontinuities (the far side of a jump to an 8-neighbour, where the
   projector's pattern is shadowed; each such pixel dropped with a probability), at grazing
   incidence (surface seen at more than ``grazing_angle_deg`` from its normal) and out of the
   sensor's range;
3. quantisation to 11-bit raw disparity through the inverse of the camera's depth model
   (:func:`dkpos.geometry.camera.depth_to_raw`, the paper's constants by default).

RGB: additive Gaussian noise per channel, then rounding to 8 bits.

Every effect has a switch, and every random draw goes through the ``generator`` passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from dkpos._checks import check_shape
from dkpos.geometry.camera import RAW_INVALID, DepthModel, depth_to_raw

__all__ = ["SensorModel"]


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
    """

    depth_noise: bool = True
    depth_noise_coeff: float = 1.425e-3
    edge_dropout: bool = True
    edge_jump: float = 0.04
    edge_dropout_prob: float = 0.6
    grazing_dropout: bool = True
    grazing_angle_deg: float = 80.0
    range_dropout: bool = True
    rgb_noise: bool = True
    rgb_noise_std: float = 1.0 / 255.0
    rgb_offset: bool = False

    def __post_init__(self) -> None:
        for key in ("depth_noise_coeff", "edge_jump", "rgb_noise_std"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"SensorModel.{key}: expected a finite number >= 0, got {v!r}")
        if not (0.0 <= self.edge_dropout_prob <= 1.0):
            raise ValueError(f"SensorModel.edge_dropout_prob: expected in [0,1], got {self.edge_dropout_prob!r}")
        if not (0.0 < self.grazing_angle_deg <= 90.0):
            raise ValueError(f"SensorModel.grazing_angle_deg: expected in (0, 90], got {self.grazing_angle_deg!r}")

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
        """``depth`` (m, any shape, NaN = no surface) plus the random error (when enabled)."""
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
        if self.edge_dropout and self.edge_dropout_prob > 0:
            z = torch.where(lost, torch.full_like(depth, float("inf")), depth)
            # the far side of a jump: some 8-neighbour nearer by more than edge_jump * z
            nearest = -torch.nn.functional.max_pool2d(-z, 3, stride=1, padding=1)
            edge = (z - nearest) > self.edge_jump * z
            if self.edge_dropout_prob < 1:
                u = torch.rand(depth.shape, generator=generator, dtype=torch.float32, device=depth.device)
                edge &= u < self.edge_dropout_prob
            lost = lost | edge
        if self.grazing_dropout and cos_incidence is not None:
            check_shape("cos_incidence", cos_incidence, list(depth.shape))
            lost = lost | (cos_incidence.abs() < math.cos(math.radians(self.grazing_angle_deg)))
        return lost

    def depth_model(self, model: DepthModel) -> DepthModel:
        """The depth model used for quantisation (range limits lifted when ``range_dropout`` is off)."""
        if self.range_dropout:
            return model
        return replace(model, min_depth=0.0, max_depth=float("inf"))

    def raw_depth(
        self,
        depth: Tensor,
        model: DepthModel,
        cos_incidence: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """Raw 11-bit readings ``(B,1,H,W)`` int64 (2047 = none) from true depth ``(B,1,H,W)`` (m)."""
        lost = self.dropout_mask(depth, cos_incidence, generator)
        measured = self.noisy_depth(depth, generator)
        raw = depth_to_raw(measured, self.depth_model(model))
        return raw.masked_fill_(lost, RAW_INVALID)

    def rgb(self, image: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """uint8 RGB ``(...)`` from a float image in [0,1] (noise added when enabled, then rounded)."""
        x = image
        if self.rgb_noise and self.rgb_noise_std > 0:
            x = x + self.rgb_noise_std * torch.randn(x.shape, generator=generator, dtype=x.dtype, device=x.device)
        return (x * 255.0 + 0.5).clamp_(0.0, 255.0).to(torch.uint8)
