"""Surface fitting with triangular facets: marching tetrahedra over an implicit function, and PLY output.

The paper validates positioning by "surface fitting as in Bloomenthal"
(Graphics Gems IV, 1994): an implicit function sampled on a grid and
polygonized cell by cell. Here each grid cube is split into six tetrahedra
around its main diagonal (Freudenthal/Kuhn subdivision, Bloomenthal's
tetrahedral mode); a tetrahedron whose corners straddle the level gives one
or two triangles with vertices linearly interpolated on its edges. Edges are
shared between neighbouring tetrahedra, so the mesh is watertight wherever
the function is known, and every vertex is a differentiable function of the
field values (gradients flow to the field, as in DMTet).

Implicit functions provided: the signed distance of a point cloud with
normals (Hoppe et al. 1992, ``f(x) = n_j . (x - p_j)`` for the nearest point
``j``, unknown farther than ``max_distance`` from the cloud, so the open
visible surface is meshed), and closed-form signed distances of the fitted
primitives (sphere, upright cylinder, box).
"""

from __future__ import annotations

import itertools
import math
import os

import torch
from torch import Tensor

from dkpos._checks import (
    check_finite,
    check_floating,
    check_int,
    check_number,
    check_same_device,
    check_shape,
    valid_points,
)
from dkpos.geometry.neighbors import knn, knn_self

__all__ = [
    "marching_tetrahedra",
    "estimate_normals",
    "cloud_sdf_grid",
    "mesh_cloud",
    "sdf_sphere",
    "sdf_cylinder",
    "sdf_box",
    "write_ply",
    "read_ply",
]

# Cube corners as bit masks: bit 0 = +x, bit 1 = +y, bit 2 = +z.
_TETS = [(0, 1 << a, (1 << a) | (1 << b), 7) for a, b, _ in itertools.permutations(range(3))]
_TET_EDGES = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
# Grid-edge directions between the two ends of a tetrahedron edge (all {0,1} vectors, low end first).
_DIRS = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, 0, 1), (0, 1, 1), (1, 1, 1)]


def _case_table() -> Tensor:
    """(16, 2, 3) tetrahedron-edge indices of the (up to two) triangles per sign case; -1 for none."""
    edge_of = {frozenset(e): i for i, e in enumerate(_TET_EDGES)}
    table = torch.full((16, 2, 3), -1, dtype=torch.int64)
    for case in range(16):
        pos = [i for i in range(4) if case >> i & 1]
        neg = [i for i in range(4) if not case >> i & 1]
        if len(pos) in (1, 3):
            lone, others = (pos[0], neg) if len(pos) == 1 else (neg[0], pos)
            table[case, 0] = torch.tensor([edge_of[frozenset((lone, o))] for o in others])
        elif len(pos) == 2:
            a, b = pos
            c, d = neg
            ac, ad, bd, bc = (edge_of[frozenset(e)] for e in ((a, c), (a, d), (b, d), (b, c)))
            table[case, 0] = torch.tensor([ac, ad, bd])
            table[case, 1] = torch.tensor([ac, bd, bc])
    return table


_TABLE = _case_table()


def marching_tetrahedra(
    field: Tensor,
    level: float = 0.0,
    origin: Tensor | None = None,
    spacing: float | Tensor = 1.0,
) -> tuple[Tensor, Tensor] | list[tuple[Tensor, Tensor]]:
    """Triangle mesh of the level set ``field == level``.

    Args:
        field: ``(X,Y,Z)`` or batched ``(B,X,Y,Z)`` samples of the implicit
            function on a regular grid (index ``[i,j,k]`` at
            ``origin + spacing * (i,j,k)``); NaN marks unknown values (no
            triangle touches them).
        level: the iso-value.
        origin: ``(3,)`` or ``(B,3)`` position of sample ``[0,0,0]`` (m),
            default 0.
        spacing: grid step (m), scalar or ``(3,)``.

    Returns:
        ``(vertices (V,3), faces (F,3) int64)`` for an unbatched field, or a
        list of them per sample. Faces are oriented so that their normals
        (right-hand rule) point towards increasing field values (outwards
        for a signed distance positive outside). Vertices are differentiable
        with respect to ``field``.
    """
    check_floating("field", field)
    single = field.dim() == 3
    if single:
        field = field[None]
    check_shape("field", field, ["B", "X", "Y", "Z"], expected="(X,Y,Z) or (B,X,Y,Z)")
    B, X, Y, Z = field.shape
    dev, dt = field.device, field.dtype
    if min(X, Y, Z) < 2:
        raise ValueError(f"field: expected at least 2 samples along each axis, got {tuple(field.shape[1:])}")
    level = check_number("level", level)
    if isinstance(origin, Tensor):
        check_same_device("field", field, origin=origin)
    org = torch.zeros(B, 3, dtype=dt, device=dev) if origin is None else torch.as_tensor(origin, dtype=dt, device=dev)
    if org.shape == (3,):
        org = org.expand(B, 3)
    check_shape("origin", org, [B, 3], expected=f"(3,) or ({B},3)")
    check_finite("origin", org)
    if isinstance(spacing, Tensor):
        check_same_device("field", field, spacing=spacing)
    elif isinstance(spacing, bool) or not isinstance(spacing, (int, float)):
        raise TypeError(f"spacing: expected a number or a (3,) tensor, got {type(spacing).__name__}")
    sp = torch.as_tensor(spacing, dtype=dt, device=dev)
    if sp.dim() > 1 or sp.numel() not in (1, 3):
        raise ValueError(f"spacing: expected a scalar or (3,), got {tuple(sp.shape)}")
    sp = sp.expand(3)
    if not bool((torch.isfinite(sp) & (sp > 0)).all()):
        raise ValueError("spacing: expected positive finite grid steps")
    if B == 0:
        return []
    strides = torch.tensor([Y * Z, Z, 1], dtype=torch.int64, device=dev)
    n_grid = X * Y * Z
    f = field.reshape(B, -1)
    with torch.no_grad():
        # all cells (B, X-1, Y-1, Z-1) as linear index of their low corner
        ci = torch.arange(X - 1, device=dev)[:, None, None] * strides[0]
        cj = torch.arange(Y - 1, device=dev)[None, :, None] * strides[1]
        ck = torch.arange(Z - 1, device=dev)[None, None, :] * strides[2]
        cell = (ci + cj + ck).reshape(-1)  # (C,)
        corner_off = torch.tensor(
            [((c & 1) * strides[0] + (c >> 1 & 1) * strides[1] + (c >> 2 & 1) * strides[2]).item() for c in range(8)],
            dtype=torch.int64,
            device=dev,
        )
        tets = torch.tensor(_TETS, dtype=torch.int64, device=dev)  # (6,4) corner ids
        verts = cell[:, None, None] + corner_off[tets][None]  # (C,6,4) grid ids
        fv = f.detach()[:, verts]  # (B,C,6,4)
        known = torch.isfinite(fv).all(-1)
        bits = (fv > level).to(torch.int64)
        case = (bits * torch.tensor([1, 2, 4, 8], device=dev)).sum(-1)
        active = known & (case != 0) & (case != 15)
        b_idx, c_idx, t_idx = active.nonzero(as_tuple=True)
        if b_idx.numel() == 0:
            empty = [(field.new_zeros((0, 3)), torch.zeros((0, 3), dtype=torch.int64, device=dev)) for _ in range(B)]
            return empty[0] if single else empty
        tv = verts[c_idx, t_idx]  # (A,4) grid ids of the active tetrahedra
        tri = _TABLE.to(dev)[case[b_idx, c_idx, t_idx]]  # (A,2,3) tet-edge ids
        has = tri[..., 0] >= 0  # (A,2)
        a_idx, s_idx = has.nonzero(as_tuple=True)
        tri_e = tri[a_idx, s_idx]  # (T,3) tet-edge ids
        te = torch.tensor(_TET_EDGES, dtype=torch.int64, device=dev)  # (6,2)
        g0 = tv[a_idx[:, None], te[tri_e, 0]]  # (T,3) grid ids of edge ends
        g1 = tv[a_idx[:, None], te[tri_e, 1]]
        lo_g, hi_g = torch.minimum(g0, g1), torch.maximum(g0, g1)
        # direction index of each edge
        d = hi_g - lo_g
        dvec = torch.stack([d // strides[0], (d % strides[0]) // strides[1], d % strides[1]], -1)
        dir_code = dvec[..., 0] + 2 * dvec[..., 1] + 4 * dvec[..., 2]  # 1..7
        code_to_dir = torch.full((8,), -1, dtype=torch.int64, device=dev)
        for i, v in enumerate(_DIRS):
            code_to_dir[v[0] + 2 * v[1] + 4 * v[2]] = i
        bt = b_idx[a_idx]  # (T,)
        edge_id = (bt[:, None] * n_grid + lo_g) * 7 + code_to_dir[dir_code]
        uniq, inv = torch.unique(edge_id.reshape(-1), return_inverse=True)
        faces = inv.reshape(-1, 3)
        # one occurrence of each unique edge
        first = torch.full((uniq.numel(),), edge_id.numel(), dtype=torch.int64, device=dev)
        first = first.scatter_reduce(0, inv, torch.arange(edge_id.numel(), device=dev), "amin")
        vb = bt[:, None].expand(-1, 3).reshape(-1)[first]
        va = lo_g.reshape(-1)[first]
        vc = hi_g.reshape(-1)[first]
        # orientation reference: from the tetrahedron's negative corners to its positive ones
        tvb = b_idx[a_idx]
        pos_mask = fv[tvb, c_idx[a_idx], t_idx[a_idx]] > level  # (T,4)
    # vertex positions (differentiable in the field)
    fa = f[vb, va]
    fc = f[vb, vc]
    t = ((level - fa) / (fc - fa)).clamp(0.0, 1.0)

    def pos(g: Tensor, b: Tensor) -> Tensor:
        ijk = torch.stack([g // strides[0], (g % strides[0]) // strides[1], g % strides[1]], -1).to(dt)
        return org[b] + ijk * sp

    vertices = pos(va, vb) + t[:, None] * (pos(vc, vb) - pos(va, vb))
    with torch.no_grad():
        tpos = pos(tv[a_idx], tvb[:, None].expand(-1, 4))  # (T,4,3)
        pm = pos_mask.to(dt)
        cp = (tpos * pm[..., None]).sum(1) / pm.sum(1, keepdim=True).clamp_min(1)
        cn = (tpos * (1 - pm)[..., None]).sum(1) / (1 - pm).sum(1, keepdim=True).clamp_min(1)
        v = vertices.detach()
        nrm = torch.linalg.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
        flip = (nrm * (cp - cn)).sum(-1) < 0
        faces = torch.where(flip[:, None], faces[:, [0, 2, 1]], faces)
        # drop degenerate triangles (two vertices on one grid node when the level hits a sample exactly)
        nd = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
        faces = faces[nd]
        fb = bt[nd]
        v_counts = torch.bincount(vb, minlength=B)
        v_start = torch.cumsum(v_counts, 0) - v_counts
        order = torch.argsort(fb, stable=True)
        faces = faces[order] - v_start[fb[order], None]
        f_counts = torch.bincount(fb, minlength=B)
    out = []
    vs = torch.split(vertices, v_counts.tolist())
    fs = torch.split(faces, f_counts.tolist())
    for b in range(B):
        out.append((vs[b], fs[b]))
    return out[0] if single else out


def estimate_normals(
    points: Tensor, valid: Tensor | None = None, k: int = 16, viewpoint: Tensor | None = None
) -> Tensor:
    """Unit normals ``(B,N,3)`` by PCA of the k nearest neighbours, oriented towards ``viewpoint``.

    The normal is the eigenvector of the smallest eigenvalue of the
    neighbourhood covariance (point included), as Open3D's
    ``estimate_normals``; its sign makes it face ``viewpoint`` (``(3,)`` or
    ``(B,3)``, default the origin: the camera for camera-frame points).
    Invalid points get NaN. ``k``: an int >= 1; ``viewpoint`` finite.
    """
    check_shape("points", points, ["B", "N", 3], expected="(B,N,3)")
    check_floating("points", points)
    k = check_int("k", k, low=1)
    B, N, _ = points.shape
    valid = valid_points(points, valid)
    _, idx = knn_self(points, k, valid)
    have = idx >= 0
    nb = torch.gather(points.nan_to_num(0.0), 1, idx.clamp_min(0).reshape(B, N * k)[..., None].expand(-1, -1, 3))
    nb = nb.reshape(B, N, k, 3)
    allp = torch.cat([points.nan_to_num(0.0)[:, :, None], nb], 2)  # (B,N,k+1,3)
    w = torch.cat([torch.ones_like(have[..., :1]), have], 2).to(points.dtype)
    mean = (allp * w[..., None]).sum(2) / w.sum(2, keepdim=True)
    q = (allp - mean[:, :, None]) * w[..., None].sqrt()
    cov = q.transpose(-1, -2) @ q
    _, vec = torch.linalg.eigh(cov)
    n = vec[..., 0]
    vp = torch.zeros(3, dtype=points.dtype, device=points.device) if viewpoint is None else viewpoint
    if isinstance(vp, Tensor):
        check_same_device("points", points, viewpoint=vp)
    vp = torch.as_tensor(vp, dtype=points.dtype, device=points.device)
    vp = vp.expand(B, 3) if vp.shape == (3,) else vp
    check_shape("viewpoint", vp, [B, 3], expected=f"(3,) or ({B},3)")
    check_finite("viewpoint", vp)
    to_view = vp[:, None] - points
    n = torch.where(((n * to_view).sum(-1) < 0)[..., None], -n, n)
    return torch.where(valid[..., None], n, torch.full_like(n, math.nan))


def cloud_sdf_grid(
    points: Tensor,
    normals: Tensor,
    valid: Tensor | None = None,
    voxel: float = 0.004,
    max_distance: float | None = None,
    padding: int = 2,
) -> tuple[Tensor, Tensor]:
    """Hoppe's signed distance of an oriented cloud sampled on a grid per sample.

    ``f(x) = n_j . (x - p_j)`` for the nearest valid point ``p_j`` (normal
    ``n_j``; positive on the side the normals face, i.e. outside a visible
    surface with normals towards the camera), NaN where the nearest point
    is farther than ``max_distance`` (default ``2 voxel``), so only the
    region the data covers is meshed.

    Returns:
        ``field`` ``(B,X,Y,Z)`` (a common shape, NaN beyond each sample's
        box) and ``origin`` ``(B,3)``; the step is ``voxel``. A sample without
        a valid point gives an all-NaN field. The grid may hold at most
        ``2**25`` nodes (``ValueError`` naming ``voxel`` otherwise).
    """
    check_shape("points", points, ["B", "N", 3], expected="(B,N,3)")
    check_floating("points", points)
    check_shape("normals", normals, list(points.shape), expected=str(tuple(points.shape)))
    check_same_device("points", points, normals=normals)
    voxel = check_number("voxel", voxel, low=0.0, low_open=True)
    if max_distance is not None:
        max_distance = check_number("max_distance", max_distance, low=0.0, low_open=True)
    padding = check_int("padding", padding, low=0)
    valid = valid_points(points, valid)
    valid = valid & torch.isfinite(normals).all(-1)
    B = points.shape[0]
    if points.shape[1] == 0:  # no point: the reductions below need one; a padding one changes nothing
        points = points.new_full((B, 1, 3), math.nan)
        normals = points.clone()
        valid = torch.zeros((B, 1), dtype=torch.bool, device=points.device)
    big = torch.finfo(points.dtype).max
    lo = torch.where(valid[..., None], points, big).amin(1) - padding * voxel
    hi = torch.where(valid[..., None], points, -big).amax(1) + padding * voxel
    empty = ~valid.any(1)
    lo = torch.where(empty[:, None], 0.0, lo)
    hi = torch.where(empty[:, None], voxel, hi)
    steps = torch.ceil((hi - lo) / voxel)
    if B and not bool((steps.amax(0).clamp_min(1) + 1).prod() <= _MAX_GRID_NODES):
        raise ValueError(
            f"voxel: a {voxel} m grid over the clouds' extent would hold more than {_MAX_GRID_NODES} nodes"
        )
    dims = steps.to(torch.int64) + 1
    X, Y, Z = (int(v) for v in dims.amax(0).clamp_min(2)) if B else (2, 2, 2)
    gi = torch.stack(
        torch.meshgrid(
            torch.arange(X, device=points.device),
            torch.arange(Y, device=points.device),
            torch.arange(Z, device=points.device),
            indexing="ij",
        ),
        -1,
    ).reshape(-1, 3)
    nodes = lo[:, None] + gi.to(points.dtype)[None] * voxel  # (B,G,3)
    inside = (gi[None] < dims[:, None]).all(-1)
    md = 2.0 * voxel if max_distance is None else max_distance
    _, idx = knn(nodes, points, 1, inside, valid, max_radius=md)
    j = idx[..., 0]
    ok = j >= 0
    pj = torch.gather(points, 1, j.clamp_min(0)[..., None].expand(-1, -1, 3))
    nj = torch.gather(normals, 1, j.clamp_min(0)[..., None].expand(-1, -1, 3))
    fval = ((nodes - pj) * nj).sum(-1)
    fval = torch.where(ok, fval, torch.full_like(fval, math.nan))
    return fval.reshape(B, X, Y, Z), lo


#: nodes of a signed-distance grid at most (about 0.8 GB of float64 node coordinates)
_MAX_GRID_NODES = 1 << 25


def mesh_cloud(
    points: Tensor,
    valid: Tensor | None = None,
    voxel: float = 0.004,
    k_normals: int = 16,
    viewpoint: Tensor | None = None,
    max_distance: float | None = None,
) -> list[tuple[Tensor, Tensor]]:
    """Triangle mesh of each cloud's visible surface (normals by PCA, Hoppe distance, marching tetrahedra).

    Args:
        points: ``(B,N,3)`` (m), e.g. the cleaned, simplified TPC.
        valid: ``(B,N)`` bool. voxel: grid step (m).
        k_normals: neighbours for the normals. viewpoint: where normals face
            (default the origin: camera-frame points).
        max_distance: how far from the data the surface is continued.

    Returns:
        one ``(vertices (V,3), faces (F,3))`` per sample (empty for a sample
        without valid points; an empty list for an empty batch).
    """
    normals = estimate_normals(points, valid, k_normals, viewpoint)
    field, origin = cloud_sdf_grid(points, normals, valid, voxel, max_distance)
    return marching_tetrahedra(field, 0.0, origin, voxel)


def sdf_sphere(x: Tensor, center: Tensor, radius: Tensor | float) -> Tensor:
    """Signed distance ``(...)`` of points ``x`` ``(...,3)`` to a sphere (negative inside)."""
    return (x - center).norm(dim=-1) - radius


def sdf_cylinder(x: Tensor, center: Tensor, axis: Tensor, radius: Tensor | float, height: Tensor | float) -> Tensor:
    """Signed distance to a capped cylinder (centre, unit axis, radius, height); exact outside and inside."""
    rel = x - center
    h = (rel * axis).sum(-1)
    rad = (rel - h[..., None] * axis).norm(dim=-1)
    dr = rad - radius
    dh = h.abs() - 0.5 * torch.as_tensor(height, dtype=x.dtype, device=x.device)
    outside = torch.stack([dr.clamp_min(0), dh.clamp_min(0)], -1).norm(dim=-1)
    return outside + torch.maximum(dr, dh).clamp_max(0)


def sdf_box(x: Tensor, center: Tensor, R: Tensor, half: Tensor) -> Tensor:
    """Signed distance to an oriented box (``R`` columns: box axes; ``half``: half sizes)."""
    q = ((x - center)[..., None, :] @ R)[..., 0, :].abs() - half
    return q.clamp_min(0).norm(dim=-1) + q.amax(-1).clamp_max(0)


def write_ply(
    path: str | os.PathLike,
    vertices: Tensor,
    faces: Tensor | None = None,
    normals: Tensor | None = None,
    colors: Tensor | None = None,
    binary: bool = True,
) -> None:
    """Write a point cloud or triangle mesh as PLY (binary little-endian or ASCII).

    Args:
        vertices: ``(V,3)`` positions (m), written as float32.
        faces: ``(F,3)`` int vertex indices (a mesh) or None (a cloud).
        normals: ``(V,3)`` optional. colors: ``(V,3)`` uint8, or float in [0,1].
        binary: binary_little_endian (default) or ascii.
    """
    check_shape("vertices", vertices, [None, 3], expected="(V,3)")
    V = vertices.shape[0]
    if faces is not None:
        check_shape("faces", faces, [None, 3], expected="(F,3)")
        if faces.is_floating_point():
            raise TypeError(f"faces: expected integer indices, got {faces.dtype}")
        if faces.numel() and (int(faces.min()) < 0 or int(faces.max()) >= V):
            raise ValueError(f"faces: indices must lie in [0, {V})")
    if normals is not None:
        check_shape("normals", normals, [V, 3], expected=f"({V},3)")
    if colors is not None:
        check_shape("colors", colors, [V, 3], expected=f"({V},3)")
        colors = (colors.clamp(0, 1) * 255).round() if colors.is_floating_point() else colors
        colors = colors.to(torch.uint8)
    import numpy as np

    cols = [vertices.detach().cpu().to(torch.float32).numpy()]
    header = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0", f"element vertex {V}"]
    header += ["property float x", "property float y", "property float z"]
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if normals is not None:
        cols.append(normals.detach().cpu().to(torch.float32).numpy())
        header += ["property float nx", "property float ny", "property float nz"]
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if colors is not None:
        cols.append(colors.cpu().numpy())
        header += ["property uchar red", "property uchar green", "property uchar blue"]
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    F = 0 if faces is None else faces.shape[0]
    if faces is not None:
        header += [f"element face {F}", "property list uchar int vertex_indices"]
    header.append("end_header")
    rec = np.empty(V, dtype=fields)
    i = 0
    for c in cols:
        for j in range(3):
            rec[fields[i][0]] = c[:, j]
            i += 1
    with open(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        if binary:
            fh.write(rec.tobytes())
            if faces is not None:
                fr = np.empty(F, dtype=[("n", "u1"), ("i", "<i4", (3,))])
                fr["n"] = 3
                fr["i"] = faces.detach().cpu().numpy().astype(np.int32)
                fh.write(fr.tobytes())
        else:
            lines = []
            for r in rec:
                lines.append(" ".join(repr(float(v)) if isinstance(v, np.floating) else str(int(v)) for v in r))
            if faces is not None:
                lines += [f"3 {a} {b} {c}" for a, b, c in faces.detach().cpu().tolist()]
            fh.write(("\n".join(lines) + ("\n" if lines else "")).encode("ascii"))


def read_ply(path: str | os.PathLike) -> tuple[Tensor, Tensor | None]:
    """Read a PLY written by :func:`write_ply` (or any float-xyz, int-list-face PLY): ``(vertices, faces)``.

    A file that is not such a PLY (no header, unknown types, too short a body) raises ``ValueError``
    naming the path.
    """
    with open(path, "rb") as fh:
        data = fh.read()
    try:
        return _parse_ply(data)
    except (ValueError, KeyError, IndexError, UnicodeDecodeError) as e:
        raise ValueError(f"path: {os.fspath(path)!r} is not a readable PLY file ({type(e).__name__}: {e})") from None


def _parse_ply(data: bytes) -> tuple[Tensor, Tensor | None]:
    import numpy as np

    end = data.index(b"end_header") + len(b"end_header")
    end = data.index(b"\n", end) + 1
    header = data[:end].decode("ascii").splitlines()
    fmt = header[1].split()[1]
    props: list[tuple[str, str]] = []
    n_v = n_f = 0
    face_types = ("u1", "<i4")
    cur = None
    npt = {"float": "<f4", "double": "<f8", "uchar": "u1", "int": "<i4", "uint": "<u4", "float32": "<f4"}
    for line in header:
        p = line.split()
        if p[0] == "element":
            cur = p[1]
            if cur == "vertex":
                n_v = int(p[2])
            elif cur == "face":
                n_f = int(p[2])
        elif p[0] == "property" and cur == "vertex":
            props.append((p[2], npt[p[1]]))
        elif p[0] == "property" and cur == "face" and p[1] == "list":
            face_types = (npt[p[2]], npt[p[3]])
    body = data[end:]
    if fmt == "binary_little_endian":
        rec = np.frombuffer(body, dtype=props, count=n_v)
        off = rec.nbytes
        faces = None
        if n_f:
            fr = np.frombuffer(body, dtype=[("n", face_types[0]), ("i", face_types[1], (3,))], count=n_f, offset=off)
            faces = torch.from_numpy(fr["i"].astype(np.int64))
        v = np.stack([rec["x"], rec["y"], rec["z"]], 1).astype(np.float32)
        return torch.from_numpy(v), faces
    rows = body.decode("ascii").split("\n")
    v = np.array([[float(t) for t in rows[i].split()[:3]] for i in range(n_v)], dtype=np.float32).reshape(-1, 3)
    faces = None
    if n_f:
        faces = torch.tensor([[int(t) for t in rows[n_v + i].split()[1:4]] for i in range(n_f)], dtype=torch.int64)
    return torch.from_numpy(v), faces
