"""The support plane of an organized cloud: batched RANSAC and a least-squares refit.

:func:`segment_plane` is Open3D's ``segment_plane(distance_threshold, ransac_n=3, num_iterations)``
on a batch of organized Kinect frames ``(B,H,W,3)``: plane hypotheses through random point triples,
each scored by its inlier count (points within ``distance_threshold``), the best refitted by least
squares (the smallest eigenvector of the inliers' covariance, as PCL's and Open3D's refits do) and
refitted again on its new inliers. Hypotheses are drawn and scored on a coarse strided subsample, the
refits run on a finer one (a plane that fills a good part of a frame has points to spare: tens of
thousands of inliers leave a statistical error far below the Kinect's depth step); the heights and the
inlier mask cover every pixel.

A prior can restrict the hypotheses: the normal within ``max_angle`` of an expected ``up`` direction
(the robot's up axis in the camera frame); and the choice: the dominant plane (most inliers) or the
lowest one (sequential RANSAC: while the points beyond the current plane, away from the camera, hold
a plane with enough support, move to it: the floor under a table that is also seen), or the highest
one (the same search toward the camera: the table top over a floor that fills more of the frame).

Conventions: a plane is ``(n, d)`` with a unit normal ``n`` and ``n . x + d = 0``, oriented toward the
camera (the origin of the cloud's frame): ``d > 0`` and ``n . x + d`` is the height of ``x`` above the
plane on the camera's side.
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

import torch
from torch import Tensor

from dkpos._checks import check_floating, check_int, check_number, check_same_device, check_shape, check_tensor

__all__ = ["PlaneFit", "segment_plane", "plane_height", "plane_basis"]

Select = Literal["dominant", "lowest", "highest"]


class PlaneFit(NamedTuple):
    """The result of :func:`segment_plane` (a tuple: ``plane, inliers, ok = segment_plane(...)``)."""

    #: ``(B,4)`` ``(n, d)``: unit normal toward the camera, offset (m), ``n . x + d = 0``; NaN where not ``ok``
    plane: Tensor
    #: ``(B,H,W)`` bool: valid pixels within ``distance_threshold`` of the plane (all False where not ``ok``)
    inliers: Tensor
    #: ``(B,)`` bool: a plane was found (enough valid points, a hypothesis passed the prior, enough inliers)
    ok: Tensor


def _check_up(up: object, B: int, ref: Tensor) -> Tensor | None:
    """``(B,3)`` unit ``up`` in ``ref``'s dtype, or None."""
    if up is None:
        return None
    up = check_tensor("up", up)
    if not up.is_floating_point():
        raise TypeError(f"up: expected a floating-point tensor, got {up.dtype}")
    check_same_device("cloud", ref, up=up)
    if up.shape == (3,):
        up = up.expand(B, 3)
    check_shape("up", up, [B, 3], expected=f"(3,) or ({B},3)")
    up = up.to(ref.dtype)
    norm = up.norm(dim=-1, keepdim=True)
    if not bool(torch.isfinite(up).all()) or bool((norm == 0).any()):
        raise ValueError("up: expected finite, non-zero directions")
    return up / norm


def plane_height(cloud: Tensor, plane: Tensor) -> Tensor:
    """Signed height ``n . x + d`` (m) of every point above its sample's plane.

    Args:
        cloud: ``(B,H,W,3)`` organized cloud (m, NaN invalid) or ``(B,N,3)`` points.
        plane: ``(B,4)`` ``(n, d)`` with a unit ``n`` (as :func:`segment_plane` returns it).

    Returns:
        ``(B,H,W)`` / ``(B,N)``: positive on the normal's side (toward the camera); NaN for invalid points.
    """
    check_floating("cloud", check_tensor("cloud", cloud))
    if cloud.dim() not in (3, 4) or cloud.shape[-1] != 3:
        raise ValueError(f"cloud: expected (B,H,W,3) or (B,N,3), got {tuple(cloud.shape)}")
    B = cloud.shape[0]
    check_shape("plane", plane, [B, 4], expected=f"({B},4)")
    check_same_device("cloud", cloud, plane=plane)
    p = plane.to(cloud.dtype)
    n = p[:, :3].reshape(B, *([1] * (cloud.dim() - 2)), 3)
    return (cloud * n).sum(-1) + p[:, 3].reshape(B, *([1] * (cloud.dim() - 2)))


def plane_basis(plane: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """An orthonormal frame of each plane: ``e1, e2, n`` ``(B,3)`` each, right-handed (``e1 x e2 = n``).

    ``e1`` is the camera's x axis projected onto the plane (its y axis where the normal is near x), so
    ``e1`` runs across the view and ``e2 = n x e1`` along the view, away from or toward the camera.
    """
    n = plane[:, :3]
    ex = torch.zeros_like(n)
    near_x = n[:, 0].abs() > 0.9
    ex[:, 0] = torch.where(near_x, 0.0, 1.0).to(n.dtype)
    ex[:, 1] = torch.where(near_x, 1.0, 0.0).to(n.dtype)
    e1 = ex - (ex * n).sum(-1, keepdim=True) * n
    e1 = e1 / e1.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(n.dtype).tiny)
    e2 = torch.linalg.cross(n, e1)
    return e1, e2, n


def segment_plane(
    cloud: Tensor,
    valid: Tensor | None = None,
    *,
    distance_threshold: float = 0.01,
    num_iterations: int = 100,
    stride: int = 16,
    refine_stride: int = 4,
    up: Tensor | None = None,
    max_angle: float = math.radians(30.0),
    select: Select = "dominant",
    min_fraction: float = 0.1,
    min_inliers: int = 50,
    refine_iterations: int = 3,
    generator: torch.Generator | None = None,
) -> PlaneFit:
    """The support plane of each organized frame: RANSAC on a subsample, least-squares refits on a finer one.

    Args:
        cloud: ``(B,H,W,3)`` organized cloud, metres, camera frame, NaN where there is no reading.
        valid: ``(B,H,W)`` bool, the pixels to use (default: the finite ones; non-finite pixels are
            never used).
        distance_threshold: m, a point closer than this to a plane is its inlier (Open3D's argument).
        num_iterations: hypotheses per frame (Open3D's argument); each a plane through 3 random valid
            pixels of the subsample.
        stride: every ``stride``-th row and column form the subsample that hypotheses are drawn from
            and scored on.
        refine_stride: the same for the least-squares refits (1: every pixel; the refit's error
            falls with the square root of its inlier count, which is large either way).
        up: ``(3,)`` or ``(B,3)`` the expected normal (toward the camera's side of the table), or None
            for no prior.
        max_angle: rad, with ``up``: a hypothesis whose normal is farther than this from ``up`` is
            rejected.
        select: ``"dominant"``: the hypothesis with most inliers; ``"lowest"``: from the dominant plane,
            move on to the best plane among the points beyond it (farther from the camera) as long as
            that plane holds at least ``min_fraction`` of the subsample's valid points (three moves
            at most); ``"highest"``: the same toward the camera (a table top over the floor).
        min_fraction: see ``select``.
        min_inliers: fewer inliers than this on the refit subsample (``refine_stride``): no plane (``ok``
            False).
        refine_iterations: least-squares refits, each on the inliers of the previous plane.
        generator: the source of the random triples (default: torch's global generator). One set of
            draws serves every sample of the batch, scaled to each sample's valid count, so a sample
            gives the same plane alone or in any batch (up to the summation order of batched
            products).

    Returns:
        :class:`PlaneFit` ``(plane (B,4), inliers (B,H,W), ok (B,))``.
    """
    fit = _segment_plane(
        cloud,
        valid,
        distance_threshold=distance_threshold,
        num_iterations=num_iterations,
        stride=stride,
        refine_stride=refine_stride,
        up=up,
        max_angle=max_angle,
        select=select,
        min_fraction=min_fraction,
        min_inliers=min_inliers,
        refine_iterations=refine_iterations,
        generator=generator,
    )
    return PlaneFit(fit.plane, fit.inliers, fit.ok)


def _segment_plane(
    cloud,
    valid,
    *,
    distance_threshold,
    num_iterations,
    stride,
    refine_stride,
    up,
    max_angle,
    select,
    min_fraction,
    min_inliers,
    refine_iterations,
    generator,
    dense_inliers=True,
) -> _Fit:
    """:func:`segment_plane` and what :func:`~dkpos.geometry.tabletop.segment_tabletop` reuses (see :class:`_Fit`)."""
    cloud = check_shape("cloud", cloud, ["B", "H", "W", 3], expected="(B,H,W,3)")
    check_floating("cloud", cloud)
    B, H, W, _ = cloud.shape
    if H == 0 or W == 0:
        raise ValueError(f"cloud: expected an image of at least one pixel, got {tuple(cloud.shape)}")
    if valid is not None:
        valid = check_shape("valid", valid, [B, H, W], expected=str((B, H, W)))
        if valid.dtype != torch.bool:
            raise TypeError(f"valid: expected a bool mask, got {valid.dtype}")
        check_same_device("cloud", cloud, valid=valid)
    thr = check_number("distance_threshold", distance_threshold, low=0.0, low_open=True)
    K = check_int("num_iterations", num_iterations, low=1)
    stride = check_int("stride", stride, low=1)
    refine_stride = check_int("refine_stride", refine_stride, low=1)
    max_angle = check_number("max_angle", max_angle, low=0.0, high=math.pi)
    if select not in ("dominant", "lowest", "highest"):
        raise ValueError(f"select: expected 'dominant', 'lowest' or 'highest', got {select!r}")
    min_fraction = check_number("min_fraction", min_fraction, low=0.0, high=1.0)
    min_inliers = check_int("min_inliers", min_inliers, low=3)
    refine_iterations = check_int("refine_iterations", refine_iterations, low=0)
    if generator is not None and not isinstance(generator, torch.Generator):
        raise TypeError(f"generator: expected a torch.Generator, got {type(generator).__name__}")
    u = _check_up(up, B, cloud)
    dev = cloud.device

    # ---- hypotheses through random triples of the subsample, scored on it
    sub, sub_valid = _subsample(cloud, valid, stride)  # (B,3,Ns) zero where invalid, (B,Ns)
    n_sub = _count(sub_valid, 1)
    draws = torch.rand((K, 3), generator=generator, device=generator.device if generator is not None else "cpu")
    draws = draws.to(device=dev, dtype=torch.float64)
    cos_max = math.cos(max_angle) if u is not None else None
    plane, count = _ransac(sub, sub_valid, draws, thr, u, cos_max)
    found = count >= 3
    if select != "dominant":
        # sequential RANSAC: while the points beyond the current plane (away from the camera; toward it for
        # "highest") hold a plane with enough support, move to it; the plane is refitted first, so its own
        # noise is not "beyond"
        side = -1.0 if select == "lowest" else 1.0
        need = torch.clamp_min(min_fraction * n_sub, 3)
        live = found.clone()
        for _ in range(_LOWEST_ROUNDS):
            plane = torch.where(live[:, None], _refit(sub, sub_valid, plane, thr, 2)[0], plane)
            beyond = sub_valid & (side * _heights(plane, sub) > 2 * thr)
            deeper, c2 = _ransac(sub, beyond, draws, thr, u, cos_max)
            live &= c2 >= need
            if not bool(live.any()):
                break
            plane = torch.where(live[:, None], deeper, plane)

    # ---- least-squares refits on the finer subsample
    ref, ref_valid = _subsample(cloud, valid, refine_stride)  # (B,3,Nr), (B,Nr)
    plane, w = _refit(ref, ref_valid, plane, thr, refine_iterations)

    # ---- every pixel: heights above the final plane (NaN propagates: invalid pixels get NaN)
    pts = cloud.reshape(B, H * W, 3).transpose(1, 2)
    h = torch.baddbmm(plane[:, 3, None, None], plane[:, None, :3], pts).view(B, H, W)
    if valid is not None:
        h = torch.where(valid, h, torch.full_like(h, math.nan))
    inliers = h.abs() < thr if dense_inliers else None
    ok = found & (_count(w, 1) >= min_inliers)
    if u is not None:
        ok &= (plane[:, :3] * u).sum(-1) >= math.cos(max_angle) - 1e-6
    if not bool(ok.all()):
        bad = ~ok
        plane = torch.where(bad[:, None], torch.full_like(plane, math.nan), plane)
        if inliers is not None:
            inliers &= ok[:, None, None]
        h = torch.where(bad[:, None, None], torch.full_like(h, math.nan), h)
        w &= ok[:, None]
    return _Fit(plane, inliers, ok, h, ref, ref_valid, w, -(-H // refine_stride), -(-W // refine_stride))


#: rounds of the sequential search of ``select="lowest"``/``"highest"`` (a table, the floor, seldom a third level)
_LOWEST_ROUNDS = 3


def _heights(plane: Tensor, pts: Tensor) -> Tensor:
    """``(B,N)`` ``n . x + d`` of planes ``(B,4)`` at points ``(B,3,N)``."""
    return torch.baddbmm(plane[:, 3, None, None], plane[:, None, :3], pts)[:, 0]


def _ransac(
    pts: Tensor, mask: Tensor, draws: Tensor, thr: float, up: Tensor | None, cos_max: float | None
) -> tuple[Tensor, Tensor]:
    """The best of the planes through the triples ``draws`` ``(K,3)`` (uniforms, scaled to each sample's
    count of ``mask``ed points) of ``pts`` ``(B,3,N)``: the plane ``(B,4)`` (toward the camera) and its inlier
    count ``(B,)`` among the masked points (-1 where no hypothesis is a plane that passes the prior)."""
    B, _, N = pts.shape
    K = draws.shape[0]
    dt = pts.dtype
    n_pts = _count(mask, 1)
    rank = (draws[None] * n_pts[:, None, None]).floor().to(torch.int64)
    rank = torch.minimum(rank, (n_pts - 1).clamp_min(0)[:, None, None])  # (B,K,3)
    cum = torch.cumsum(mask, 1)  # the (r+1)-th masked point is where cum first reaches r+1
    pos = torch.searchsorted(cum, (rank + 1).reshape(B, 3 * K)).clamp_max(max(N - 1, 0))
    tri = pts.gather(2, pos[:, None].expand(B, 3, 3 * K)).transpose(1, 2).reshape(B, K, 3, 3)
    a, b, c = tri.unbind(2)
    ab, ac = b - a, c - a
    nrm = torch.linalg.cross(ab, ac)
    length = nrm.norm(dim=-1)
    # a near-degenerate triple (repeated or collinear points) spans no plane: its normal is round-off
    good = (length > 1e-6 * ab.norm(dim=-1) * ac.norm(dim=-1)) & (n_pts >= 3)[:, None]
    nrm = nrm / length.clamp_min(torch.finfo(dt).tiny)[..., None]
    off = -(nrm * a).sum(-1)
    flip = off < 0  # toward the camera: the origin on the positive side
    nrm = torch.where(flip[..., None], -nrm, nrm)
    off = torch.where(flip, -off, off)
    if up is not None:
        good &= (nrm * up[:, None]).sum(-1) >= cos_max - 1e-12
    # inlier counts without a widened copy: sign(thr - |h|) is +1 for an inlier and -1 otherwise (a tie has
    # probability 0), and a product with the mask sums it over the masked points
    h = torch.baddbmm(off[..., None], nrm, pts)  # (B,K,N)
    h.abs_().neg_().add_(thr).sign_()
    count = ((torch.bmm(h, mask[..., None].to(dt))[..., 0] + n_pts[:, None]) * 0.5).round()  # (B,K)
    count = torch.where(good, count, torch.full_like(count, -1))
    best = count.argmax(1)
    plane = torch.cat([nrm, off[..., None]], -1).gather(1, best[:, None, None].expand(B, 1, 4))[:, 0]
    return plane, count.gather(1, best[:, None])[:, 0]


def _refit(pts: Tensor, mask: Tensor, plane: Tensor, thr: float, iterations: int) -> tuple[Tensor, Tensor]:
    """Least-squares refits of ``plane`` ``(B,4)``, each on the masked points of ``pts`` ``(B,3,N)`` within
    ``thr`` of the previous plane; returns the plane (toward the camera) and its final inliers ``(B,N)``.

    The moments are taken in coordinates centred on the first plane's inliers, so that they do not cancel
    in float32; the normal is the smallest eigenvector of the inliers' covariance (float64).
    """
    B, _, N = pts.shape
    dt = pts.dtype
    near = (_heights(plane, pts).abs_() < thr) & mask
    c0 = torch.bmm(pts, near[..., None].to(dt))[..., 0] / _count(near, 1).clamp_min(1)[:, None].to(dt)  # (B,3)
    A = torch.empty((B, 4, N), dtype=dt, device=pts.device)  # rows x, y, z, 1 (0 for masked-out points)
    torch.sub(pts, c0[..., None], out=A[:, :3])
    A[:, :3] *= mask[:, None]
    A[:, 3] = mask
    pc = torch.cat([plane[:, :3], (plane[:, 3] + (plane[:, :3] * c0).sum(-1))[:, None]], -1)  # centred
    for _ in range(iterations):
        w = (torch.bmm(pc[:, None], A)[:, 0].abs_() < thr) & mask
        M = torch.bmm(A * w[:, None], A.transpose(1, 2)).to(torch.float64)  # (B,4,4) moments of the inliers
        n_in = M[:, 3, 3]
        mean = M[:, :3, 3] / n_in.clamp_min(1)[:, None]
        cov = M[:, :3, :3] / n_in.clamp_min(1)[:, None, None] - mean[:, :, None] * mean[:, None, :]
        n_new = torch.linalg.eigh(cov)[1][..., 0]  # the smallest eigenvector: the normal of the LS plane
        n_new = torch.where(((n_new * pc[:, :3].to(torch.float64)).sum(-1) < 0)[:, None], -n_new, n_new)
        new = torch.cat([n_new, -(n_new * mean).sum(-1, keepdim=True)], -1).to(dt)
        pc = torch.where((n_in >= 3)[:, None], new, pc)
    w = (torch.bmm(pc[:, None], A)[:, 0].abs_() < thr) & mask
    plane = torch.cat([pc[:, :3], (pc[:, 3] - (pc[:, :3] * c0).sum(-1))[:, None]], -1)  # the cloud's frame
    return torch.where((plane[:, 3] < 0)[:, None], -plane, plane), w


class _Fit(NamedTuple):
    plane: Tensor  #: (B,4)
    inliers: Tensor | None  #: (B,H,W) bool (None without ``dense_inliers``)
    ok: Tensor  #: (B,) bool
    height: Tensor  #: (B,H,W) height above the plane, NaN for invalid pixels and samples without a plane
    ref: Tensor  #: (B,3,Nr) the refit subsample (zero where invalid), row-major on its (Hr,Wr) grid
    ref_valid: Tensor  #: (B,Nr) bool its valid points
    ref_inliers: Tensor  #: (B,Nr) bool its inliers of the final plane
    ref_rows: int  #: Hr
    ref_cols: int  #: Wr


def _count(mask: Tensor, dim: int) -> Tensor:
    """Number of True entries of a bool tensor along ``dim`` (int32; summed as bytes, without a widened copy)."""
    return mask.view(torch.uint8).sum(dim, dtype=torch.int32)


def _subsample(cloud: Tensor, valid: Tensor | None, stride: int) -> tuple[Tensor, Tensor]:
    """Every ``stride``-th row and column as coordinate planes: ``(B,3,Ns)`` points (zero where invalid) and
    ``(B,Ns)`` validity, row-major on the subsampled grid."""
    B, H, W, _ = cloud.shape
    n = (-(-H // stride)) * (-(-W // stride))  # spelled out: -1 is ambiguous for an empty batch
    sub = cloud[:, ::stride, ::stride].permute(0, 3, 1, 2).reshape(B, 3, n)
    ok = torch.isfinite(sub.sum(1))
    if valid is not None:
        ok &= valid[:, ::stride, ::stride].reshape(B, n)
    return sub.nan_to_num(0.0, 0.0, 0.0) * ok[:, None], ok
