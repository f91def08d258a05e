"""Min-max feature scaling with MATLAB ``mapminmax`` semantics (paper, "Network training").

The paper normalises the sample set to [0,1] before training. ``mapminmax``
works per feature (column here, row in MATLAB)::

    y = (ymax - ymin) * (x - xmin) / (xmax - xmin) + ymin

with ``xmin``/``xmax`` fitted on the training data only. A constant feature
(``xmax == xmin``, or a range so small the gain would exceed 1e14) gets gain 1
and offset ``xmin``, so its training value maps to ``ymin`` and it can never
produce an infinity; that is what MATLAB does.

The scaler is an ``nn.Module`` whose fitted statistics are buffers, so it is
saved in the classifier's ``state_dict`` beside the network weights.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from dkpos._checks import check_finite, check_floating, check_shape

__all__ = ["MinMaxScaler", "NotFittedError"]

_MAX_GAIN = 1e14  # mapminmax treats a larger gain as a constant feature


class NotFittedError(ValueError):
    """A scaler or classifier was used before it was fitted / trained."""


class MinMaxScaler(nn.Module):
    """Per-feature affine map of the training range onto ``[ymin, ymax]``.

    Args:
        num_features: F, the number of features (columns).
        ymin, ymax: the target range; the paper's is [0, 1].

    Buffers (saved in ``state_dict``): ``xoffset (F,)``, ``gain (F,)`` and
    ``fitted`` (a 0-d bool tensor).
    """

    def __init__(self, num_features: int, ymin: float = 0.0, ymax: float = 1.0):
        super().__init__()
        if isinstance(num_features, bool) or not isinstance(num_features, int) or num_features < 1:
            raise ValueError(f"num_features: expected a positive int, got {num_features!r}")
        if not (float(ymax) > float(ymin)):
            raise ValueError(f"ymin, ymax: expected ymin < ymax, got ymin={ymin!r}, ymax={ymax!r}")
        self.num_features = num_features
        self.ymin = float(ymin)
        self.ymax = float(ymax)
        self.register_buffer("xoffset", torch.zeros(num_features, dtype=torch.float64))
        self.register_buffer("gain", torch.ones(num_features, dtype=torch.float64))
        self.register_buffer("fitted", torch.tensor(False))

    def extra_repr(self) -> str:
        return f"num_features={self.num_features}, ymin={self.ymin}, ymax={self.ymax}, fitted={bool(self.fitted)}"

    def _check_input(self, name: str, x: Tensor) -> Tensor:
        check_shape(name, x, ("...", self.num_features), expected=f"(...,{self.num_features})")
        check_floating(name, x)
        return x

    @torch.no_grad()
    def fit(self, x: Tensor) -> MinMaxScaler:
        """Fit the per-feature range on training features ``x (N,F)`` (finite, N >= 1); returns ``self``."""
        check_shape("x", x, ("N", self.num_features), expected=f"(N,{self.num_features})")
        check_floating("x", x)
        check_finite("x", x)
        if x.shape[0] == 0:
            raise ValueError("x: expected at least one sample to fit the scaler, got 0")
        xmin = x.amin(dim=0).to(torch.float64)
        xmax = x.amax(dim=0).to(torch.float64)
        xrange = xmax - xmin
        gain = (self.ymax - self.ymin) / xrange
        fix = (xrange == 0) | ~torch.isfinite(gain) | (gain.abs() > _MAX_GAIN)
        gain = torch.where(fix, torch.ones_like(gain), gain)
        self.xoffset = xmin.to(self.xoffset.device)
        self.gain = gain.to(self.gain.device)
        self.fitted = torch.tensor(True, device=self.fitted.device)
        return self

    def _require_fitted(self) -> None:
        if not bool(self.fitted):
            raise NotFittedError("MinMaxScaler: not fitted; call fit(train_features) or load a trained checkpoint")

    def forward(self, x: Tensor) -> Tensor:
        """Scale ``x (...,F)`` (same dtype/device out); differentiable in ``x``."""
        return self.transform(x)

    def transform(self, x: Tensor) -> Tensor:
        """``y = (x - xmin) * gain + ymin`` for ``x (...,F)``; returns ``(...,F)`` in x's dtype."""
        self._check_input("x", x)
        self._require_fitted()
        off = self.xoffset.to(device=x.device, dtype=x.dtype)
        gain = self.gain.to(device=x.device, dtype=x.dtype)
        return (x - off) * gain + self.ymin

    def inverse_transform(self, y: Tensor) -> Tensor:
        """The inverse map, ``x = (y - ymin) / gain + xmin`` for ``y (...,F)``."""
        self._check_input("y", y)
        self._require_fitted()
        off = self.xoffset.to(device=y.device, dtype=y.dtype)
        gain = self.gain.to(device=y.device, dtype=y.dtype)
        return (y - self.ymin) / gain + off

    def fit_transform(self, x: Tensor) -> Tensor:
        """``fit(x)`` then ``transform(x)``."""
        return self.fit(x).transform(x)
