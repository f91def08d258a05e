"""Procedural solid textures (functions of a 3-D point, so they stick to surfaces).

Both return a scalar field in [0, 1] that the renderer turns into a low-contrast
albedo modulation (``albedo * (1 + amplitude * (field - 0.5))``): enough for
the image to look like a real table and wall, not so much that a gray-level
threshold confuses them with the dark target.
"""

from __future__ import annotations

import torch
from torch import Tensor

from dkpos._checks import check_shape

__all__ = ["checker", "value_noise", "value_noise_2d"]


def checker(points: Tensor, scale: Tensor | float) -> Tensor:
    """3-D checkerboard: ``(floor(x/s) + floor(y/s) + floor(z/s)) mod 2`` for points ``(...,3)`` (m).

    Returns ``(...)`` in {0, 1} with the points' dtype; ``scale`` (m, the square size) broadcasts
    against ``(...)``.
    """
    check_shape("points", points, ["...", 3])
    s = torch.as_tensor(scale, dtype=points.dtype, device=points.device)
    cells = torch.floor(points / s[..., None]).to(torch.int64).sum(-1)
    return (cells % 2).to(points.dtype)


_LATTICE_SIZE = 64
_LATTICES: dict = {}


def _lattice(dtype: torch.dtype, device) -> Tensor:
    """A fixed ``(L^3,)`` table of uniform values in [0,1) (the same for every call, seeded)."""
    key = (dtype, str(device))
    if key not in _LATTICES:
        g = torch.Generator().manual_seed(20160101)
        _LATTICES[key] = torch.rand(_LATTICE_SIZE**3, generator=g, dtype=torch.float64).to(dtype=dtype, device=device)
    return _LATTICES[key]


def value_noise(points: Tensor, scale: Tensor | float, seed: Tensor | int = 0, octaves: int = 2) -> Tensor:
    """Smooth value noise: trilinear interpolation (smoothstep weights) of lattice values.

    The lattice is a fixed periodic table of 64^3 uniform values; ``seed`` shifts the lattice
    coordinates (a different seed reads a different part of the table, hence a different
    pattern), so the field is a pure function of ``(points, scale, seed)``.

    Args:
        points: ``(...,3)`` (m).
        scale: lattice spacing of the first octave (m), broadcasting against ``(...)``.
        seed: integer seed, broadcasting against ``(...)``.
        octaves: number of octaves, each at half the spacing and half the weight.

    Returns:
        ``(...)`` in [0, 1], the points' dtype.
    """
    check_shape("points", points, ["...", 3])
    if not isinstance(octaves, int) or octaves < 1:
        raise ValueError(f"octaves: expected an int >= 1, got {octaves!r}")
    L = _LATTICE_SIZE
    table = _lattice(points.dtype, points.device)
    s = torch.as_tensor(scale, dtype=points.dtype, device=points.device)
    seed_t = torch.as_tensor(seed, dtype=torch.int64, device=points.device).expand(points.shape[:-1])
    total = torch.zeros(points.shape[:-1], dtype=points.dtype, device=points.device)
    weight_sum = 0.0
    w = 1.0
    for o in range(octaves):
        x = points / (s[..., None] / (2**o))
        i0 = torch.floor(x)
        f = x - i0
        f = f * f * (3.0 - 2.0 * f)
        sh = seed_t * 7919 + 31 * o
        ix, iy, iz = i0.to(torch.int64).unbind(-1)
        ix, iy, iz = ix + sh, iy + sh // L, iz + sh // (L * L)
        fx, fy, fz = f.unbind(-1)
        acc = torch.zeros_like(total)
        for dx in (0, 1):
            wx = fx if dx else 1.0 - fx
            cx = ((ix + dx) % L) * (L * L)
            for dy in (0, 1):
                wxy = wx * (fy if dy else 1.0 - fy)
                cxy = cx + ((iy + dy) % L) * L
                for dz in (0, 1):
                    wz = fz if dz else 1.0 - fz
                    acc = acc + wxy * wz * table[cxy + (iz + dz) % L]
        total = total + w * acc
        weight_sum += w
        w *= 0.5
    return total / weight_sum


def value_noise_2d(points: Tensor, scale: Tensor | float, seed: Tensor | int = 0) -> Tensor:
    """One octave of :func:`value_noise` on a plane: bilinear in the first two coordinates of
    ``points (...,2+)`` (m), half the lattice reads of the 3-D field. Returns ``(...)`` in [0, 1]."""
    if not isinstance(points, Tensor) or points.dim() < 1 or points.shape[-1] < 2:
        raise ValueError(f"points: expected (...,2) or more coordinates, got {getattr(points, 'shape', None)}")
    L = _LATTICE_SIZE
    table = _lattice(points.dtype, points.device)
    s = torch.as_tensor(scale, dtype=points.dtype, device=points.device)
    sh = torch.as_tensor(seed, dtype=torch.int64, device=points.device).expand(points.shape[:-1]) * 7919
    x = points[..., 0] / s
    y = points[..., 1] / s
    ix0, iy0 = torch.floor(x), torch.floor(y)
    fx, fy = x - ix0, y - iy0
    fx = fx * fx * (3.0 - 2.0 * fx)
    fy = fy * fy * (3.0 - 2.0 * fy)
    ix = ix0.to(torch.int64) + sh
    iy = iy0.to(torch.int64) + sh // L
    plane = (sh // (L * L)) % L
    cx0, cx1 = (ix % L) * (L * L), ((ix + 1) % L) * (L * L)
    cy0, cy1 = (iy % L) * L, ((iy + 1) % L) * L
    v00, v01 = table[cx0 + cy0 + plane], table[cx0 + cy1 + plane]
    v10, v11 = table[cx1 + cy0 + plane], table[cx1 + cy1 + plane]
    return (1 - fx) * ((1 - fy) * v00 + fy * v01) + fx * ((1 - fy) * v10 + fy * v11)
