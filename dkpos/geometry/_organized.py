"""Organized clouds (one point per pixel) as coordinate planes, and the certified image-window search.

:func:`_padded_planes` and :func:`_shifted` give every pixel's image neighbours as strided views of
padded coordinate planes (no copy); the outlier removals of :mod:`~dkpos.geometry.cloud` and
:func:`~dkpos.geometry.organized_knn_sum` build on them. The search: :func:`_window_pass` finds
each pixel's k nearest among its window's points with a count check, :class:`_RayBounds` bounds the
distance to every point outside the window from the data alone, and :func:`_window_brute_force`
searches grown windows for the pixels the bound does not certify.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dkpos.geometry._knn_engines import _dist2_p, _take_p


def _padded_planes(cloud: Tensor, pad: int) -> tuple[Tensor, Tensor, float]:
    """``(3,B,H+2p,W+2p)`` contiguous coordinate planes; invalid and off-image pixels are moved far away.

    The far point is ``(F,F,F)`` with ``F = 1000 (1 + max |coordinate|)``: it lies more than ``F``
    from every valid point, while two valid points are less than ``F / 100`` apart, so a distance
    above ``F / 2`` marks a neighbour that does not exist. Returns the planes, the ``(B,H,W)`` bool
    validity and ``F``.
    """
    B, H, W, _ = cloud.shape
    valid = torch.isfinite(cloud).all(-1)
    m = float(cloud.detach().nan_to_num(0.0, 0.0, 0.0).abs().amax()) if cloud.numel() else 0.0
    far = 1000.0 * (1.0 + m)
    planes = cloud.new_full((3, B, H + 2 * pad, W + 2 * pad), far)
    inner = planes[:, :, pad : pad + H, pad : pad + W]
    inner.copy_(cloud.permute(3, 0, 1, 2))
    inner.masked_fill_(~valid[None].expand(3, -1, -1, -1), far)
    return planes, valid, far


def _shifted(plane: Tensor, pad: int, r0: int, r1: int, W: int, R: int) -> Tensor:
    """``(2R+1,2R+1,B,r1-r0,W)`` strided view of one padded plane ``(B,Hp,Wp)``: entry ``[dy+R, dx+R, b, r, u]``
    is the plane at pixel ``(r0 + r + dy, u + dx)`` (no copy)."""
    B, Hp, Wp = plane.shape
    s = plane.stride()
    return plane.as_strided(
        (2 * R + 1, 2 * R + 1, B, r1 - r0, W),
        (s[1], s[2], s[0], s[1], s[2]),
        plane.storage_offset() + (pad + r0 - R) * s[1] + (pad - R) * s[2],
    )


def _window_order(window: int) -> list[int]:
    """Flat indices into the ``window x window`` square of its cells, centre excluded, nearest first."""
    R = window // 2
    offs = [(dy, dx) for dy in range(-R, R + 1) for dx in range(-R, R + 1) if (dy, dx) != (0, 0)]
    offs.sort(key=lambda o: (o[0] ** 2 + o[1] ** 2, o))
    return [(dy + R) * window + (dx + R) for dy, dx in offs]


class _RayBounds:
    """Lower bounds on the distance from a pixel's point to every point ``m`` or more rows or columns away.

    Derived from the data, with no camera model: the points of the columns ``>= u + m`` all satisfy
    ``x / z >= a``, ``a`` the smallest ``x / z`` there, so they lie in the half-space ``x - a z >= 0``,
    whose distance from a point is ``max(0, a z - x) / sqrt(1 + a^2)``; likewise to the left (largest
    ``x / z`` of the columns ``<= u - m``) and for the rows with ``y / z``. The bound is the smallest of
    the four. It needs ``z > 0`` for every valid point: a sample with any other point gets 0 (nothing
    is certified there, the grid search takes over).
    """

    def __init__(self, cloud: Tensor, valid: Tensor):
        B, H, W, _ = cloud.shape
        self.H, self.W = H, W
        x, y, z = cloud.unbind(-1)
        zs = torch.where(valid, z, torch.ones_like(z))
        inf = math.inf
        lines = []
        for slope, dim in ((x / zs, 1), (y / zs, 2)):  # columns (reduce over rows), then rows
            lo = torch.where(valid, slope, torch.full_like(slope, inf)).amin(dim)  # (B,n)
            hi = torch.where(valid, slope, torch.full_like(slope, -inf)).amax(dim)
            suf = torch.flip(torch.cummin(torch.flip(lo, [1]), 1).values, [1])  # min over lines >= i
            pre = torch.cummax(hi, 1).values  # max over lines <= i
            lines.append((suf, pre))
        self.lines = lines
        self.bad = (valid & ~(z > 0)).flatten(1).any(1)  # (B,)
        self.eps = torch.finfo(cloud.dtype).eps

    def radius(self, p: Tensor, b: Tensor, row: Tensor, col: Tensor, m: Tensor | int) -> Tensor:
        """The bound for points ``p`` (Q,3) at pixels ``(row, col)`` of samples ``b`` (Q,), offset ``m``."""
        x, y, z = p.unbind(-1)
        g = torch.full_like(x, math.inf)
        for (suf, pre), pos, n, coord in ((self.lines[0], col, self.W, x), (self.lines[1], row, self.H, y)):
            for side in (1, -1):
                j = pos + side * m
                inside = (j >= 0) & (j < n)
                jc = j.clamp(0, n - 1)
                a = (suf if side > 0 else pre)[b, jc]
                fin = inside & torch.isfinite(a)
                af = torch.where(fin, a, torch.zeros_like(a))
                d = (side * (af * z - coord) / torch.sqrt(1 + af * af)).clamp_min(0)
                g = torch.minimum(g, torch.where(fin, d, torch.full_like(d, math.inf)))
        g = torch.where(self.bad[b], torch.zeros_like(g), g)
        # round-off margin: computed coordinates and distances are a few ulps off
        return g * (1 - 64 * self.eps) - 64 * self.eps * (x.abs() + y.abs() + z.abs())


def _window_pass(planes: Tensor, far: float, H: int, W: int, pad: int, k: int, window: int, depth: int, rows: int):
    """The k-distance sum of each pixel's point among its window's points, with an exact count check.

    Per band of rows: the distances to all ``n = window^2 - 1`` window points (strided views, a few
    large ops); a guess ``t`` of the k-th smallest by a streaming pass over them, nearest pixels first,
    that keeps the ``depth`` largest of the k smallest seen so far (each update a median of three, one
    ``clamp``); then the exact check ``#{d < t} < k <= #{d <= t}`` (``t`` is the k-th smallest), under
    which ``t`` maximizes the concave ``F(t) = sum_i min(d_i, t) - (n - k) t`` and ``F(t)`` is the sum
    of the k smallest.

    Returns ``t`` (B,H,W) (where the check holds, the k-th smallest), the sum ``F(t)``
    (B,H,W), ``ok`` (B,H,W) bool (the check held and ``t`` is a real distance) and ``ub`` (B,H,W), an
    upper bound on the true k-th distance (the largest of the first k window distances; ``inf`` if
    one of them is missing).
    """
    B = planes.shape[1]
    R = window // 2
    n_all = window * window
    order = _window_order(window)
    centre = R * window + R
    D = min(depth, k)
    X, Y, Z = planes.unbind(0)
    t_out = planes.new_empty((B, H, W))
    s_out = planes.new_empty((B, H, W))
    ok_out = torch.empty((B, H, W), dtype=torch.bool, device=planes.device)
    ub_out = planes.new_empty((B, H, W))
    rows = max(1, min(rows, H))
    dbuf = planes.new_empty((window, window, B, rows, W))
    tbuf = torch.empty_like(dbuf)
    slots = planes.new_empty((D, B, rows, W))
    for r0 in range(0, H, rows):
        r1 = min(H, r0 + rows)
        h = r1 - r0
        d, tmp = dbuf[:, :, :, :h], tbuf[:, :, :, :h]
        for plane, first in ((X, True), (Y, False), (Z, False)):
            c = plane[:, pad + r0 : pad + r1, pad : pad + W]
            torch.sub(_shifted(plane, pad, r0, r1, W, R), c, out=d if first else tmp)
            if first:
                d.square_()
            else:
                d.addcmul_(tmp, tmp)
        d.sqrt_()
        d = d.view(n_all, B, h, W)
        tmp = tmp.view(n_all, B, h, W)
        d[centre] = math.inf  # the point itself
        t = list(slots[:, :, :h].unbind(0))
        for x in t:
            x.fill_(-math.inf)
        for i in order[:k]:  # the D largest of the first k, sorted: insert v, drop the smallest
            v = d[i]
            for level in range(D - 1, 0, -1):
                torch.clamp(v, min=t[level], max=t[level - 1], out=t[level])
            torch.maximum(t[0], v, out=t[0])
        ub = t[0].clone()
        for i in order[k:]:  # a nearer one replaces the largest kept: keep the D largest of the k smallest
            v = d[i]
            for level in range(D - 1):
                torch.clamp(v, min=t[level + 1], max=t[level], out=t[level])
            torch.minimum(t[D - 1], v, out=t[D - 1])
        g = t[0]
        torch.sub(g, d, out=tmp).sign_()
        p = tmp.sum(0)
        q = tmp.abs_().sum(0)
        n_lt, n_gt = (q + p) * 0.5, (q - p) * 0.5
        torch.minimum(d, g, out=tmp)
        total = tmp.sum(0).sub_(g, alpha=n_all - k)
        t_out[:, r0:r1] = g
        s_out[:, r0:r1] = total
        ok_out[:, r0:r1] = (n_lt < k) & (n_gt <= n_all - k) & (g < 0.5 * far)
        ub_out[:, r0:r1] = torch.where(ub < 0.5 * far, ub, math.inf)
    return t_out, s_out, ok_out, ub_out


def _window_brute_force(
    flat_p: Tensor, b: Tensor, row: Tensor, col: Tensor, M: int, H: int, W: int, k: int, budget: int
) -> tuple[Tensor, Tensor, Tensor]:
    """k nearest among the points of the ``(2M+1)^2`` window around each query pixel (itself excluded).

    ``flat_p`` is the cloud as coordinate planes ``(3,B*H*W)`` (NaN invalid). Returns the sum of the
    distances, their count (finite ones) and the k-th distance (``inf`` if fewer), each ``(Q,)``.
    """
    L = 2 * M + 1
    Q = b.numel()
    dev = flat_p.device
    s_out = flat_p.new_empty(Q)
    n_out = torch.empty(Q, dtype=torch.int64, device=dev)
    t_out = flat_p.new_empty(Q)
    off = torch.arange(-M, M + 1, device=dev)
    per = max(1, budget // (L * L))
    kk = min(k, L * L)
    for s in range(0, Q, per):
        e = min(Q, s + per)
        rr = row[s:e, None, None] + off[None, :, None]  # (q,L,1)
        cc = col[s:e, None, None] + off[None, None, :]  # (q,1,L)
        inside = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
        me = (rr == row[s:e, None, None]) & (cc == col[s:e, None, None])
        pix = (b[s:e, None, None] * H + rr.clamp(0, H - 1)) * W + cc.clamp(0, W - 1)
        q = flat_p.index_select(1, ((b[s:e] * H + row[s:e]) * W + col[s:e]))
        d2 = _dist2_p(_take_p(flat_p, pix.view(e - s, L * L)), q[..., None])
        d2 = d2.masked_fill((~inside | me).reshape(e - s, L * L), math.inf).nan_to_num_(nan=math.inf, posinf=math.inf)
        v = torch.topk(d2, kk, dim=1, largest=False).values.sqrt_()
        fin = torch.isfinite(v)
        s_out[s:e] = torch.where(fin, v, torch.zeros_like(v)).sum(1)
        n_out[s:e] = fin.sum(1)
        t_out[s:e] = v[:, -1] if kk == k else math.inf
    return s_out, n_out, t_out
