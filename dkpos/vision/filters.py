"""Median filter (paper, "Image preprocessing", second step).

``cv2.medianBlur`` semantics: a ``k x k`` window, replicated borders, exact
for every dtype. The 3x3 and 5x5 cases (without autograd) sort each vertical
run of ``k`` pixels once, shared by the ``k`` windows that contain it, then
select each window's median from the shifted sorted columns with a pruned
min/max network (3x3: 6 + 12 operations, the ``med3(max of lows, med of mids,
min of highs)`` scheme; 5x5: 18 + 98, against 202 for kornia's network), run
block by block in cache-sized scratch buffers (:mod:`dkpos.vision._median_net`,
:mod:`dkpos.vision._selection`). With autograd, and for other odd sizes, the
same ideas run on whole shifted views (forgetful selection for other sizes).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dkpos._checks import check_number, check_same_device
from dkpos.vision._median_net import median_programs
from dkpos.vision._selection import run_program
from dkpos.vision._util import (
    check_image,
    check_odd_ksize,
    check_temperature,
    chunk_slices,
    pad_constant,
    pad_replicate,
)

__all__ = ["median_blur", "sobel", "canny", "fuse_edges"]


def _sort2(a: Tensor, b: Tensor) -> tuple[Tensor, Tensor]:
    return torch.minimum(a, b), torch.maximum(a, b)


def _med3(a: Tensor, b: Tensor, c: Tensor) -> Tensor:
    lo, hi = _sort2(a, b)
    return torch.maximum(lo, torch.minimum(hi, c))


def _median3x3_autograd(p: Tensor) -> Tensor:
    a, b, c = p[..., :-2, :], p[..., 1:-1, :], p[..., 2:, :]
    l1, h1 = _sort2(a, b)
    lo, t = _sort2(l1, c)
    mid, hi = _sort2(h1, t)
    w = p.shape[-1] - 2
    max_lo = torch.maximum(torch.maximum(lo[..., 0:w], lo[..., 1 : w + 1]), lo[..., 2 : w + 2])
    min_hi = torch.minimum(torch.minimum(hi[..., 0:w], hi[..., 1 : w + 1]), hi[..., 2 : w + 2])
    med_mid = _med3(mid[..., 0:w], mid[..., 1 : w + 1], mid[..., 2 : w + 2])
    return _med3(max_lo, med_mid, min_hi)


def _median3x3(p: Tensor) -> Tensor:
    """Median of 3x3 windows of a replicate-padded (by 1) tensor; few allocations (``out=`` reuse)."""
    if p.requires_grad:
        return _median3x3_autograd(p)
    # sort each vertical triple once (shared by three windows): lo <= mid <= hi, each (..., H, W+2)
    a, b, c = p[..., :-2, :], p[..., 1:-1, :], p[..., 2:, :]
    t1 = torch.minimum(a, b)
    hi = torch.maximum(a, b)
    lo = torch.minimum(t1, c)
    torch.maximum(t1, c, out=t1)
    mid = torch.minimum(hi, t1)
    torch.maximum(hi, t1, out=hi)
    w = p.shape[-1] - 2
    v = [slice(0, w), slice(1, w + 1), slice(2, w + 2)]
    # max of the lows -> t1[..., :w]
    max_lo = t1[..., v[0]]
    torch.maximum(lo[..., v[0]], lo[..., v[1]], out=max_lo)
    torch.maximum(max_lo, lo[..., v[2]], out=max_lo)
    # min of the highs -> lo[..., :w] (lo is free now)
    min_hi = lo[..., v[0]]
    torch.minimum(hi[..., v[0]], hi[..., v[1]], out=min_hi)
    torch.minimum(min_hi, hi[..., v[2]], out=min_hi)
    # median of the mids -> out
    s1 = hi[..., v[0]]  # hi is free now
    torch.minimum(mid[..., v[0]], mid[..., v[1]], out=s1)
    out = torch.maximum(mid[..., v[0]], mid[..., v[1]])
    torch.minimum(out, mid[..., v[2]], out=out)
    torch.maximum(s1, out, out=out)
    # med3(max_lo, med_mid, min_hi)
    s2 = mid[..., v[0]]  # mid is free now
    torch.minimum(max_lo, out, out=s2)
    torch.maximum(max_lo, out, out=out)
    torch.minimum(out, min_hi, out=out)
    torch.maximum(s2, out, out=out)
    return out


def _sort3(a: Tensor, b: Tensor, c: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    l1, h1 = _sort2(a, b)
    lo, t = _sort2(l1, c)
    mid, hi = _sort2(h1, t)
    return lo, mid, hi


def _extract_min_max(vals: list[Tensor]) -> list[Tensor]:
    """Drop one minimum and one maximum from a list of same-shaped tensors (elementwise).

    Pairs are compare-exchanged so that every element is bounded below by a
    member of ``lows`` and above by a member of ``highs`` (an odd element joins
    the first pair as a sorted triple whose middle is neither); the minimum of
    ``lows`` and the maximum of ``highs`` are then bubbled out.
    """
    n = len(vals)
    half = n // 2
    lows, highs, neutral = [], [], []
    start = 0
    if n % 2:
        lo, md, hi = _sort3(vals[0], vals[n - 1], vals[half])
        lows.append(lo)
        highs.append(hi)
        neutral.append(md)
        start = 1
    for i in range(start, half):
        lo, hi = _sort2(vals[i], vals[n - 1 - i])
        lows.append(lo)
        highs.append(hi)
    for i in range(1, len(lows)):
        lows[0], lows[i] = _sort2(lows[0], lows[i])
        highs[i], highs[0] = _sort2(highs[0], highs[i])
    return lows[1:] + highs[1:] + neutral


def _median_of_list(vals: list[Tensor]) -> Tensor:
    """Elementwise median of an odd number of same-shaped tensors by forgetful selection."""
    n = len(vals)
    half = n // 2  # the median is the element of rank ``half`` (0-based)
    if n <= 3:
        return vals[0] if n == 1 else _med3(*vals)
    cur = vals[: half + 2]
    nxt = half + 2
    while True:
        cur = _extract_min_max(cur)
        if nxt < n:
            cur.append(vals[nxt])
            nxt += 1
        if len(cur) <= 3 and nxt >= n:
            break
    return cur[0] if len(cur) == 1 else _med3(*cur)


def _median_forgetful(p: Tensor, k: int, h: int, w: int) -> Tensor:
    return _median_of_list([p[..., i : i + h, j : j + w] for i in range(k) for j in range(k)])


# an optimal 5-input sorting network (9 compare-exchanges)
_NET5 = ((0, 1), (3, 4), (2, 4), (2, 3), (0, 3), (0, 2), (1, 4), (1, 3), (1, 2))


def _run_network(vals: list[Tensor], net, needed: list[int]) -> list[Tensor]:
    """Evaluate a compare-exchange network, computing only what the ``needed`` outputs depend on."""
    need = set(needed)
    live = []
    for i, j in reversed(net):
        li, lj = i in need, j in need
        live.append((li, lj))
        if li or lj:
            need |= {i, j}
    vals = list(vals)
    for (i, j), (li, lj) in zip(net, reversed(live)):
        a, b = vals[i], vals[j]
        if li:
            vals[i] = torch.minimum(a, b)
        if lj:
            vals[j] = torch.maximum(a, b)
    return [vals[q] for q in needed]


# after sorting the columns of a 5x5 window and then its rows, the median of the 25 values is the median of
# these 13 entries (row -> sorted columns kept): the 6 others on each side are provably below / above it
_MED5_KEEP = {0: [3, 4], 1: [2, 3, 4], 2: [1, 2, 3], 3: [0, 1, 2], 4: [0, 1]}


def _median5x5(p: Tensor, h: int, w: int) -> Tensor:
    """5x5 median: columns sorted once (shared by five windows), rows partially sorted, then 13 candidates."""
    cols = _run_network([p[..., i : i + h, :] for i in range(5)], _NET5, [0, 1, 2, 3, 4])
    cand: list[Tensor] = []
    for r, keep in _MED5_KEEP.items():
        cand += _run_network([cols[r][..., c : c + w] for c in range(5)], _NET5, keep)
    return _median_of_list(cand)


# pixels per block of the blocked median and per intra-op thread: a thread's share of the padded block, the
# sorted columns and the window program's scratch planes (about 25 one-byte planes for 5x5 on uint8) stays in
# cache (L2/L3), and the blocks are few enough that per-op overhead and thread barriers stay small
_MEDIAN_BLOCK_PIXELS = {3: 1 << 19, 5: 1 << 19}


def _median_blocked(x: Tensor, k: int) -> Tensor:
    """``k x k`` median (k in 3, 5) of ``(B,C,H,W)`` without autograd, block by block.

    Each block (whole frames, or bands of full-width rows) is replicate-padded
    into a small buffer; its columns are sorted once by the column program and
    the window program selects each window's median from the shifted sorted
    columns (:mod:`dkpos.vision._median_net`), every pass in reused scratch.
    """
    b, c, h, w = x.shape
    frames = x.reshape(b * c, h, w)
    n = frames.shape[0]
    out = torch.empty((n, h, w), dtype=x.dtype, device=x.device)
    if n == 0:
        return out.view(b, c, h, w)
    r = k // 2
    col_prog, win_prog = median_programs(k)
    if x.device.type == "cpu":
        bn, bh = chunk_slices(n, h, w + 2 * r, _MEDIAN_BLOCK_PIXELS[k] * max(1, torch.get_num_threads()))
    else:  # one block: no cache to fit
        bn, bh = n, h
    bn, bh = min(bn, n), min(bh, h)
    pad = x.new_empty((bn, bh + 2 * r, w + 2 * r))
    col_slots = [x.new_empty((bn, bh, w + 2 * r)) for _ in range(col_prog.n_slots)]
    win_slots = [x.new_empty((bn, bh, w)) for _ in range(win_prog.n_slots)]
    for t0 in range(0, n, bn):
        t1 = min(n, t0 + bn)
        nt = t1 - t0
        for y0 in range(0, h, bh):
            y1 = min(h, y0 + bh)
            m = y1 - y0
            p = pad[:nt, : m + 2 * r]
            # rows y0 - r .. y1 + r of the frames, rows outside the image replicated, then the side columns
            top, bottom = y0 - r, y1 + r
            ya, yb = max(top, 0), min(bottom, h)
            src = frames[t0:t1]
            p[:, ya - top : yb - top, r : r + w] = src[:, ya:yb]
            if ya > top:
                p[:, : ya - top, r : r + w] = src[:, :1]
            if yb < bottom:
                p[:, yb - top :, r : r + w] = src[:, h - 1 :]
            p[:, :, :r] = p[:, :, r : r + 1]
            p[:, :, r + w :] = p[:, :, r + w - 1 : r + w]
            cols = run_program(
                col_prog,
                [p[:, i : i + m] for i in range(k)],
                [sl[:nt, :m] for sl in col_slots],
                [None] * k,
            )
            run_program(
                win_prog,
                [cols[i][..., s : s + w] for i in range(k) for s in range(k)],
                [sl[:nt, :m] for sl in win_slots],
                [out[t0:t1, y0:y1]],
            )
    return out.view(b, c, h, w)


def median_blur(x: Tensor, ksize: int = 3) -> Tensor:
    """Median of each ``ksize x ksize`` window, borders replicated (``cv2.medianBlur``).

    Args:
        x: ``(B,C,H,W)``, any real dtype (uint8 for the fast exact hard path;
            floating works too and passes gradients to the selected pixels). A NaN
            pixel (no reading) makes every window holding it NaN.
        ksize: odd window side (3 and 5 are the paper's sizes; any odd size works).

    Returns:
        ``(B,C,H,W)``, same dtype and device as ``x``.
    """
    x = check_image("x", x, None)
    k = check_odd_ksize("ksize", ksize)
    if x.dtype == torch.bool:
        raise TypeError("x: expected a numeric image, got bool")
    if k == 1:
        return x.clone()
    if k in (3, 5) and not (x.requires_grad and torch.is_grad_enabled()):
        return _median_blocked(x, k)
    r = k // 2
    p = pad_replicate(x, r)
    if k == 3:
        return _median3x3(p)
    if k == 5:
        return _median5x5(p, x.shape[-2], x.shape[-1])
    return _median_forgetful(p, k, x.shape[-2], x.shape[-1])


# ----------------------------------------------------------------------------------------------------------------------
# Canny (paper: "the weighted fusion between the input image and its canny operator detection")

_TG22 = 13573  # round(tan(22.5 deg) * 2**15), OpenCV's fixed-point direction test
_TAN22 = math.tan(math.pi / 8)


def sobel(x: Tensor) -> tuple[Tensor, Tensor]:
    """3x3 Sobel derivatives with replicated borders (as ``cv2.Sobel(..., ksize=3, BORDER_REPLICATE)``).

    Args:
        x: ``(B,C,H,W)``; uint8 gives int16 exactly (OpenCV's ``CV_16S``), floating keeps its dtype
            (a NaN pixel makes the derivatives of the pixels around it NaN).

    Returns:
        ``(dx, dy)``, each ``(B,C,H,W)``: ``dx`` along columns (u), ``dy`` along rows (v).
    """
    x = check_image("x", x, None)
    if x.dtype == torch.uint8:
        x = x.to(torch.int16)
    elif not x.is_floating_point():
        raise TypeError(f"x: expected uint8 or a floating dtype, got {x.dtype}")
    p = pad_replicate(x, 1)
    sv = p[..., :-2, :] + 2 * p[..., 1:-1, :] + p[..., 2:, :]  # vertical smoothing (H, W+2)
    dx = sv[..., 2:] - sv[..., :-2]
    sh = p[..., :-2] + 2 * p[..., 1:-1] + p[..., 2:]  # horizontal smoothing (H+2, W)
    dy = sh[..., 2:, :] - sh[..., :-2, :]
    return dx, dy


def _sobel_l1_u8(x: Tensor, pixels: int = 1 << 18) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`sobel` of uint8 ``(B,C,H,W)`` and the L1 magnitude ``|dx| + |dy|``, all int16, exactly.

    Runs in blocks of about ``pixels`` pixels (whole frames, or bands of rows
    with a one-row halo) so the int16 temporaries stay in cache: three times
    faster than the whole-batch passes on 73 Kinect frames.
    """
    from dkpos.vision._util import chunk_slices

    B, C, H, W = x.shape
    N = B * C
    xs = x.reshape(N, H, W)
    dx = torch.empty(N, H, W, dtype=torch.int16, device=x.device)
    dy = torch.empty_like(dx)
    mag = torch.empty_like(dx)
    nf, rows = chunk_slices(N, H, W, pixels)
    for f0 in range(0, N, nf):
        f1 = min(N, f0 + nf)
        for r0 in range(0, H, rows):
            r1 = min(H, r0 + rows)
            band = xs[f0:f1, max(r0 - 1, 0) : min(r1 + 1, H)].to(torch.int16)
            parts = [band[:, :1]] if r0 == 0 else []  # replicated border rows
            parts.append(band)
            if r1 == H:
                parts.append(band[:, -1:])
            band = torch.cat(parts, 1) if len(parts) > 1 else band
            band = torch.cat([band[..., :1], band, band[..., -1:]], -1)  # replicated border columns
            sv = band[:, :-2] + band[:, 2:]
            sv += band[:, 1:-1] * 2
            ox = dx[f0:f1, r0:r1]
            torch.sub(sv[..., 2:], sv[..., :-2], out=ox)
            sh = band[..., :-2] + band[..., 2:]
            sh += band[..., 1:-1] * 2
            oy = dy[f0:f1, r0:r1]
            torch.sub(sh[:, 2:], sh[:, :-2], out=oy)
            om = mag[f0:f1, r0:r1]
            torch.abs(ox, out=om)
            om += oy.abs()  # <= 2040: int16 is enough
    return dx.view(B, C, H, W), dy.view(B, C, H, W), mag.view(B, C, H, W)


def _canny_core(x: Tensor, low: float, high: float, l2: bool) -> Tensor:
    """Hard edge map (bool, shape of ``x``) of OpenCV's Canny.

    Dense work is limited to the Sobel pass and the ``magnitude > low`` test;
    non-maximum suppression and hysteresis run on the (few) pixels above the
    low threshold only.
    """
    from dkpos.vision.components import sparse_pixel_roots

    fast_l1 = x.dtype == torch.uint8 and not l2 and not x.requires_grad
    dx, dy, mag = _sobel_l1_u8(x) if fast_l1 else (*sobel(x), None)
    integer = not dx.is_floating_point()
    if integer:
        if l2:
            low, high = min(32767.0, low), min(32767.0, high)
            low = low * low if low > 0 else low
            high = high * high if high > 0 else high
            dxi, dyi = dx.to(torch.int32), dy.to(torch.int32)
            mag = dxi * dxi + dyi * dyi
        elif mag is None:
            mag = dx.abs()
            mag += dy.abs()  # <= 2040: int16 is enough
        lo_t, hi_t = math.floor(low), math.floor(high)
    else:
        mag = dx * dx + dy * dy if l2 else dx.abs() + dy.abs()
        lo_t, hi_t = (low * low, high * high) if l2 else (low, high)
    shape = mag.shape
    h, w = shape[-2], shape[-1]
    mp = pad_constant(mag, 1, 1, 1, 1, 0).reshape(-1)  # magnitude outside the image is 0
    if integer:
        above = mag > torch.full_like(mag, max(min(lo_t, torch.iinfo(mag.dtype).max), -1))
    else:
        above = mag > lo_t
    p = above.reshape(-1).nonzero().squeeze(1)  # the only pixels that can be edges
    out = torch.zeros(mag.numel(), dtype=torch.bool, device=x.device)
    if p.numel() == 0:
        return out.view(shape)
    img, rem = p // (h * w), p % (h * w)
    yy, xx = rem // w, rem % w
    wp = w + 2
    q = (img * (h + 2) + yy + 1) * wp + xx + 1  # position in the padded magnitude
    m = mp[q]
    gx, gy = dx.reshape(-1)[p], dy.reshape(-1)[p]
    if integer:
        ax, ay = gx.abs().to(torch.int32), gy.abs().to(torch.int32) << 15
        tg22x = ax * _TG22
        horizontal = ay < tg22x
        vertical = ~horizontal & (ay > tg22x + (ax << 16))
    else:
        ax, ay = gx.abs(), gy.abs()
        horizontal = ay < ax * _TAN22
        vertical = ~horizontal & (ay > ax * (_TAN22 + 2.0))
    diagonal = ~horizontal & ~vertical
    s = torch.where((gx < 0) == (gy < 0), 1, -1)  # OpenCV: s = (dx ^ dy) < 0 ? -1 : 1
    # neighbour offsets (in the padded image) to compare against: a = "before", b = "after"
    off_a = torch.where(horizontal, -1, torch.where(vertical, -wp, -wp - s))
    off_b = torch.where(horizontal, 1, torch.where(vertical, wp, wp + s))
    ma, mb = mp[q + off_a], mp[q + off_b]
    nms = (m > ma) & torch.where(diagonal, m > mb, m >= mb)
    cand = p[nms]
    if cand.numel() == 0:
        return out.view(shape)
    strong = m[nms] > hi_t
    roots = sparse_pixel_roots(cand, h, w, connectivity=8)
    has_strong = torch.zeros(cand.numel(), dtype=torch.bool, device=x.device)
    has_strong[roots[strong]] = True
    out[cand[has_strong[roots]]] = True
    return out.view(shape)


def canny(
    x: Tensor,
    low: float,
    high: float,
    l2_gradient: bool = False,
    temperature: float | None = None,
) -> Tensor:
    """Canny edges as ``cv2.Canny(x, low, high, apertureSize=3, L2gradient=l2_gradient)``.

    No smoothing (OpenCV's Canny has none; blur first if wanted), 3x3 Sobel
    with replicated borders, L1 (default) or L2 magnitude, OpenCV's
    fixed-point non-maximum suppression, and 8-connected hysteresis (weak
    pixels are kept when their component of candidates holds a strong one).

    Args:
        x: ``(B,C,H,W)``; uint8 reproduces OpenCV exactly (thresholds on the raw
            Sobel scale, 0..2040 for L1); floating runs the same algorithm in
            floating point (thresholds on the Sobel scale of ``x``'s units, so
            for [0,1] images divide OpenCV's thresholds by 255).
        low, high: hysteresis thresholds, ``0 <= low <= high`` (finite); with
            ``l2_gradient`` they apply to ``sqrt(dx^2 + dy^2)``. (OpenCV swaps a
            reversed pair silently; here it is an error.)
        l2_gradient: use the L2 magnitude instead of ``|dx| + |dy|``.
        temperature: ``None`` for the hard bool edge map; otherwise a soft map
            ``edges * sigmoid((magnitude - low) / temperature)`` (the edge set is
            chosen hard, its strength is differentiable in ``x``; it tends to the
            hard map as the temperature goes to 0). Floating ``x`` only.

    Returns:
        ``(B,C,H,W)`` bool (hard) or floating (soft). A NaN pixel of a floating
        image (no reading) makes no edge, nor do the pixels whose Sobel window
        holds it; the soft map is exactly 0 there, with zero gradient.
    """
    x = check_image("x", x, None)
    if x.dtype != torch.uint8 and not x.is_floating_point():
        raise TypeError(f"x: expected uint8 or a floating dtype, got {x.dtype}")
    low = check_number("low", low, low=0.0)
    high = check_number("high", high, low=0.0)
    if low > high:
        raise ValueError(f"low, high: expected low <= high, got low={low}, high={high}")
    if not isinstance(l2_gradient, bool):
        raise TypeError(f"l2_gradient: expected a bool, got {type(l2_gradient).__name__}")
    tau = check_temperature(temperature)
    if tau is None:
        return _canny_core(x.detach(), low, high, l2_gradient)
    if not x.is_floating_point():
        raise TypeError(f"x: the soft mode (temperature) needs a floating image, got {x.dtype}")
    edges = _canny_core(x.detach(), low, high, l2_gradient)
    bad = ~torch.isfinite(x)
    if bool(bad.any()):  # the strength of the (hard-gated) edges must carry no NaN, forward or backward
        x = torch.where(bad, torch.zeros_like(x), x)
    dx, dy = sobel(x)
    if l2_gradient:
        mag = torch.sqrt(dx * dx + dy * dy + torch.finfo(x.dtype).tiny)
    else:
        mag = dx.abs() + dy.abs()
    return edges * torch.sigmoid((mag - low) / tau)


def fuse_edges(
    image: Tensor, edges: Tensor, alpha: float = 0.5, beta: float | None = None, gamma: float = 0.0
) -> Tensor:
    """The paper's weighted fusion of an image with its Canny edges, ``alpha * image + beta * edges + gamma``.

    As ``cv2.addWeighted(image, alpha, edges_255, beta, gamma)`` on uint8 images
    (edges at 255, float32 arithmetic, rounded half to even, saturated).

    Args:
        image: ``(B,C,H,W)`` uint8 or floating in [0,1] (NaN pixels stay NaN).
        edges: ``(B,C,H,W)`` on the device of ``image``: bool, uint8 (0..255) or floating in
            [0,1] (a soft edge map).
        alpha, beta: finite weights (``beta`` defaults to ``1 - alpha``).
        gamma: offset, in the units of ``image``.

    Returns:
        ``(B,C,H,W)``: uint8 for uint8 ``image``, else floating clamped to [0,1].
    """
    image = check_image("image", image, None)
    edges = check_image("edges", edges, None)
    if image.shape != edges.shape:
        raise ValueError(f"edges: expected the shape of image {tuple(image.shape)}, got {tuple(edges.shape)}")
    check_same_device("image", image, edges=edges)
    if edges.dtype not in (torch.bool, torch.uint8) and not edges.is_floating_point():
        raise TypeError(f"edges: expected a bool, uint8 or floating edge map, got {edges.dtype}")
    alpha = check_number("alpha", alpha)
    gamma = check_number("gamma", gamma)
    b_ = 1.0 - alpha if beta is None else check_number("beta", beta)
    if image.dtype == torch.uint8:
        if edges.is_floating_point():
            e = edges.to(torch.float32) * 255.0
        else:
            e = edges.to(torch.float32) * 255.0 if edges.dtype == torch.bool else edges.to(torch.float32)
        a32 = torch.tensor(alpha, dtype=torch.float32)
        b32 = torch.tensor(b_, dtype=torch.float32)
        g32 = torch.tensor(gamma, dtype=torch.float32)
        y = image.to(torch.float32) * a32 + e * b32 + g32
        return torch.round(y).clamp_(0, 255).to(torch.uint8)
    if not image.is_floating_point():
        raise TypeError(f"image: expected uint8 or a floating dtype, got {image.dtype}")
    e = edges.to(image.dtype) / 255.0 if edges.dtype == torch.uint8 else edges.to(image.dtype)
    return (alpha * image + b_ * e + gamma).clamp(0.0, 1.0)
