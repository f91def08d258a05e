"""Batched SE(3) and SO(3) helpers (the paper's "Coordinate frames transforming").

Conventions (DESIGN.md): ``T_a_b`` maps coordinates in frame ``b`` to frame
``a``, ``p_a = T_a_b @ p_b``; so ``T_base_cam = T_base_ee @ T_ee_cam``.
Transforms are ``(...,4,4)`` homogeneous matrices, rotations ``(...,3,3)``,
points ``(...,3)``. Leading dimensions broadcast. dtype and device follow the
inputs (the tensors of one call must share both: ``TypeError``/``ValueError``
otherwise), and every function is differentiable.

NaN policy: a transform, rotation, translation, angle or rotation vector with
a NaN or infinite entry is refused (``ValueError`` naming the argument); a
transform is a parameter, one bad entry would corrupt every point. Points
are data: :func:`transform_points` maps a NaN point (an invalid pixel of an
organized cloud) to a NaN point.
"""

from __future__ import annotations

import torch
from torch import Tensor

from dkpos._checks import check_finite, check_floating, check_same_device, check_same_dtype, check_shape
from dkpos.config import RIGID_TOLERANCE

__all__ = [
    "make_transform",
    "translation",
    "rotation_part",
    "translation_part",
    "compose",
    "invert",
    "transform_points",
    "rot_x",
    "rot_y",
    "rot_z",
    "skew",
    "vee",
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
]


def _check_param(name: str, x: Tensor, pattern: list) -> Tensor:
    """A transform-like parameter: the shape, a floating dtype, finite entries."""
    check_shape(name, x, pattern)
    check_floating(name, x)
    check_finite(name, x)
    return x


def make_transform(rotation: Tensor | None = None, translation: Tensor | None = None) -> Tensor:
    """Build ``(...,4,4)`` from a rotation ``(...,3,3)`` and/or a translation ``(...,3)``.

    Either may be omitted (identity rotation / zero translation); leading
    dimensions broadcast.
    """
    if rotation is None and translation is None:
        raise ValueError("rotation, translation: give a rotation, a translation or both")
    if rotation is not None:
        _check_param("rotation", rotation, ["...", 3, 3])
    if translation is not None:
        _check_param("translation", translation, ["...", 3])
    if rotation is not None and translation is not None:
        check_same_dtype("rotation", rotation, translation=translation)
        check_same_device("rotation", rotation, translation=translation)
    ref = rotation if rotation is not None else translation
    if rotation is None:
        rotation = torch.eye(3, dtype=ref.dtype, device=ref.device).expand(*translation.shape[:-1], 3, 3)
    if translation is None:
        translation = rotation.new_zeros(rotation.shape[:-1])
    lead = torch.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    rotation = rotation.expand(*lead, 3, 3)
    translation = translation.expand(*lead, 3)
    top = torch.cat([rotation, translation[..., None]], dim=-1)
    bottom = torch.zeros(*lead, 1, 4, dtype=top.dtype, device=top.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def translation(t: Tensor) -> Tensor:
    """Pure translation ``(...,4,4)`` from ``t`` ``(...,3)`` in metres."""
    return make_transform(translation=t)


def rotation_part(T: Tensor) -> Tensor:
    """``(...,3,3)`` rotation block of ``T`` ``(...,4,4)``."""
    _check_param("T", T, ["...", 4, 4])
    return T[..., :3, :3]


def translation_part(T: Tensor) -> Tensor:
    """``(...,3)`` translation column of ``T`` ``(...,4,4)``."""
    _check_param("T", T, ["...", 4, 4])
    return T[..., :3, 3]


def compose(*transforms: Tensor) -> Tensor:
    """Product ``T1 @ T2 @ ... @ Tk`` of ``(...,4,4)`` transforms, broadcasting."""
    if not transforms:
        raise ValueError("transforms: give at least one transform")
    for i, T in enumerate(transforms):
        _check_param(f"transforms[{i}]", T, ["...", 4, 4])
    others = {f"transforms[{i}]": T for i, T in enumerate(transforms[1:], start=1)}
    check_same_dtype("transforms[0]", transforms[0], **others)
    check_same_device("transforms[0]", transforms[0], **others)
    out = transforms[0]
    for T in transforms[1:]:
        out = out @ T
    return out


def invert(T: Tensor) -> Tensor:
    """Closed-form inverse of a rigid transform ``(...,4,4)``: ``[R^T, -R^T t]``."""
    _check_param("T", T, ["...", 4, 4])
    R_t = T[..., :3, :3].transpose(-1, -2)
    t = T[..., :3, 3]
    return make_transform(R_t, -(R_t @ t[..., None])[..., 0])


def transform_points(T: Tensor, points: Tensor) -> Tensor:
    """Apply ``T`` ``(...,4,4)`` to ``points`` ``(...,3)``: ``R p + t``.

    Leading dimensions broadcast: for a batch of clouds ``(B,N,3)`` and
    transforms ``(B,4,4)`` pass ``T[:, None]``. ``T`` must be finite; NaN
    points stay NaN. Both floating, of one dtype and device.
    """
    _check_param("T", T, ["...", 4, 4])
    check_shape("points", points, ["...", 3])
    check_floating("points", points)
    check_same_dtype("T", T, points=points)
    check_same_device("T", T, points=points)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    return (R @ points[..., None])[..., 0] + t


def _axis_rotation(angle: Tensor, axis: int) -> Tensor:
    if isinstance(angle, bool) or not isinstance(angle, (Tensor, int, float)):
        raise TypeError(f"angle: expected a tensor or a number, got {type(angle).__name__}")
    angle = torch.as_tensor(angle)
    if angle.dtype == torch.bool or angle.is_complex():
        raise TypeError(f"angle: expected real angles, got {angle.dtype}")
    if not angle.is_floating_point():
        angle = angle.to(torch.get_default_dtype())
    check_finite("angle", angle)
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    if axis == 0:
        rows = [one, zero, zero, zero, c, -s, zero, s, c]
    elif axis == 1:
        rows = [c, zero, s, zero, one, zero, -s, zero, c]
    else:
        rows = [c, -s, zero, s, c, zero, zero, zero, one]
    return torch.stack(rows, dim=-1).reshape(*angle.shape, 3, 3)


def rot_x(angle: Tensor | float) -> Tensor:
    """Rotation ``(...,3,3)`` about x by ``angle`` ``(...)`` radians."""
    return _axis_rotation(angle, 0)


def rot_y(angle: Tensor | float) -> Tensor:
    """Rotation ``(...,3,3)`` about y by ``angle`` ``(...)`` radians."""
    return _axis_rotation(angle, 1)


def rot_z(angle: Tensor | float) -> Tensor:
    """Rotation ``(...,3,3)`` about z by ``angle`` ``(...)`` radians."""
    return _axis_rotation(angle, 2)


def skew(v: Tensor) -> Tensor:
    """Cross-product matrix ``(...,3,3)`` of ``v`` ``(...,3)``: ``skew(a) @ b == a x b``."""
    _check_param("v", v, ["...", 3])
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*v.shape, 3)


def vee(M: Tensor) -> Tensor:
    """Inverse of :func:`skew` on the antisymmetric part of ``M`` ``(...,3,3)`` -> ``(...,3)``."""
    _check_param("M", M, ["...", 3, 3])
    return 0.5 * torch.stack(
        [M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]], dim=-1
    )


def axis_angle_to_matrix(axis_angle: Tensor) -> Tensor:
    """Rodrigues' formula: rotation vector ``(...,3)`` (axis * angle, radians) -> ``(...,3,3)``.

    Stable and differentiable at zero angle (Taylor series of sin(x)/x and
    (1-cos x)/x^2 below a small threshold).
    """
    _check_param("axis_angle", axis_angle, ["...", 3])
    theta2 = (axis_angle * axis_angle).sum(-1)
    small = theta2 < 1e-8
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = theta2_safe.sqrt()
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2_safe)
    K = skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def matrix_to_axis_angle(R: Tensor) -> Tensor:
    """Rotation matrix ``(...,3,3)`` -> rotation vector ``(...,3)``, angle in [0, pi].

    Three regimes keep it accurate everywhere: a series near angle 0, the
    general ``vee(R - R^T) / (2 sin)`` form, and near pi the axis from the
    symmetric part ``(R + R^T)/2 = cos I + (1 - cos) n n^T``, where the
    antisymmetric part vanishes and the general form loses all precision.
    At exactly pi the sign of the axis is arbitrary (both are correct).
    """
    _check_param("R", R, ["...", 3, 3])
    v = vee(R)  # sin(theta) * n
    cos = ((R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1) / 2).clamp(-1.0, 1.0)
    sin2 = (v * v).sum(-1)
    eps = 1e-12 if R.dtype == torch.float64 else 1e-6
    small = (sin2 < eps) & (cos > 0)
    near_pi = cos < -0.9
    general = ~(small | near_pi)

    # Small angle: theta/sin(theta) ~ 1 + sin^2/6 needs no square root.
    out_small = v * (1 + sin2 / 6)[..., None]

    # General: theta = atan2(|v|, cos).
    sin_safe = torch.where(general, sin2, torch.ones_like(sin2)).sqrt()
    theta_g = torch.atan2(sin_safe, cos)
    out_general = v * (theta_g / sin_safe)[..., None]

    # Near pi: n n^T = (sym - cos I) / (1 - cos); take the best-conditioned column.
    sym = 0.5 * (R + R.transpose(-1, -2))
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    one_minus_cos = torch.where(near_pi, 1 - cos, torch.ones_like(cos))
    nn_t = (sym - cos[..., None, None] * eye) / one_minus_cos[..., None, None]
    diag = torch.diagonal(nn_t, dim1=-2, dim2=-1)
    k = diag.argmax(-1)
    col = torch.gather(nn_t, -1, k[..., None, None].expand(*k.shape, 3, 1))[..., 0]
    col_norm2 = (col * col).sum(-1)
    col_norm = torch.where(near_pi, col_norm2, torch.ones_like(col_norm2)).clamp_min(1e-30).sqrt()
    n = col / col_norm[..., None]
    sign = torch.where((n * v).sum(-1) < 0, -torch.ones_like(cos), torch.ones_like(cos))
    n = n * sign[..., None]
    has_sin = near_pi & (sin2 > 0)
    sin_pi = torch.where(has_sin, sin2, torch.ones_like(sin2)).sqrt()
    sin_pi = torch.where(has_sin, sin_pi, torch.zeros_like(sin_pi))
    theta_pi = torch.atan2(sin_pi, cos)
    out_pi = n * theta_pi[..., None]

    out = torch.where(small[..., None], out_small, out_general)
    return torch.where(near_pi[..., None], out_pi, out)


# Quaternions are ``(...,4)`` in the order ``(x, y, z, w)``: the scalar part last, as TUM RGB-D's
# ``groundtruth.txt`` (``qx qy qz qw``), ROS and ``scipy.spatial.transform.Rotation`` store them. A unit
# quaternion ``q`` rotates ``v`` to ``q v q*`` (Hamilton product); ``q`` and ``-q`` are the same rotation.


def quaternion_to_matrix(q: Tensor) -> Tensor:
    """Quaternions ``(...,4)`` ``(x, y, z, w)`` -> rotation matrices ``(...,3,3)``.

    ``q`` is normalised first, so any non-zero multiple of a unit quaternion
    gives its rotation (a motion-capture file rounds its quaternions); a zero
    quaternion, which is no rotation, is refused (``ValueError``).
    """
    _check_param("q", q, ["...", 4])
    x, y, z, w = q.unbind(-1)
    norm = (x * x + y * y + z * z + w * w).sqrt()
    if bool((norm == 0).any()):
        raise ValueError("q: expected non-zero quaternions, got a zero one (it is no rotation)")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def matrix_to_quaternion(R: Tensor) -> Tensor:
    """Rotation matrices ``(...,3,3)`` -> unit quaternions ``(...,4)`` ``(x, y, z, w)`` with ``w >= 0``.

    Shepperd's method: of ``4w^2, 4x^2, 4y^2, 4z^2`` (linear in the diagonal
    of ``R``) the largest is taken first and the other three components are
    divided by it, so the result is accurate for every rotation, at 0 and at
    pi included. The four candidates sum to 4, so the divisor is at least 2.
    ``R`` should be a rotation; the result is normalised either way. At
    ``w = 0`` (a half turn) ``q`` and ``-q`` both have ``w >= 0`` and either
    may come back.
    """
    _check_param("R", R, ["...", 3, 3])
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    cand = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    k = cand.argmax(-1)
    s = cand.gather(-1, k[..., None])[..., 0].sqrt() * 2  # 4 |largest component|, >= 2
    # (w, x, y, z) computed from each candidate; row k is the accurate one
    wxyz = torch.stack(
        [
            torch.stack([s / 4, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s], -1),
            torch.stack([(m21 - m12) / s, s / 4, (m01 + m10) / s, (m02 + m20) / s], -1),
            torch.stack([(m02 - m20) / s, (m01 + m10) / s, s / 4, (m12 + m21) / s], -1),
            torch.stack([(m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, s / 4], -1),
        ],
        -2,
    )
    w, x, y, z = wxyz.gather(-2, k[..., None, None].expand(*k.shape, 1, 4))[..., 0, :].unbind(-1)
    norm = (x * x + y * y + z * z + w * w).sqrt()
    q = torch.stack([x, y, z, w], -1) / norm[..., None]
    return torch.where(q[..., 3:] < 0, -q, q)


def se3_exp(xi: Tensor) -> Tensor:
    """The SE(3) exponential of twists ``xi (...,6) = (v, w)`` (m, rad) -> ``(...,4,4)``.

    ``R = exp([w]x)`` (Rodrigues), ``t = V v`` with ``V = I + (1 - cos)/th^2 [w]x + (th - sin)/th^3 [w]x^2``;
    the series below a small angle keep it exact and differentiable at ``xi = 0`` (where it is I).
    A camera correction ``T_base_cam @ se3_exp(xi)`` moves the camera in its own frame.
    """
    check_shape("xi", xi, ["...", 6], expected="(...,6)")
    check_floating("xi", xi)
    v, w = xi[..., :3], xi[..., 3:]
    th2 = (w * w).sum(-1)
    small = th2 < 1e-6
    th2s = torch.where(small, torch.ones_like(th2), th2)
    th = th2s.sqrt()
    b = torch.where(small, 0.5 - th2 / 24, (1 - torch.cos(th)) / th2s)
    c = torch.where(small, 1.0 / 6 - th2 / 120, (th - torch.sin(th)) / (th2s * th))
    K = skew(w)
    eye = torch.eye(3, dtype=xi.dtype, device=xi.device).expand(K.shape)
    V = eye + b[..., None, None] * K + c[..., None, None] * (K @ K)
    R = axis_angle_to_matrix(w)
    t = (V @ v[..., None])[..., 0]
    top = torch.cat([R, t[..., None]], -1)
    bottom = torch.zeros(*xi.shape[:-1], 1, 4, dtype=xi.dtype, device=xi.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], -2)


def pose_error(T_a: Tensor, T_b: Tensor) -> tuple[Tensor, Tensor]:
    """Translation (m) and rotation angle (rad) between poses ``(...,4,4)``: ``(...,)`` each."""
    check_shape("T_a", T_a, ["...", 4, 4])
    check_shape("T_b", T_b, ["...", 4, 4])
    dt = (T_a[..., :3, 3] - T_b[..., :3, 3]).norm(dim=-1)
    R = T_a[..., :3, :3].transpose(-1, -2) @ T_b[..., :3, :3]
    cos = ((R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return dt, torch.acos(cos)


def check_rigid(name: str, T: Tensor, tol: float = RIGID_TOLERANCE) -> None:
    """Refuse poses ``(B,4,4)`` that are not finite rigid transforms, naming the first bad one.

    Rigid: an orthonormal rotation (``|R^T R - I| <= tol``, ``det R > 0``) and the last row ``0 0 0 1``; the
    tolerance is the config's (:data:`dkpos.config.RIGID_TOLERANCE`), so a pose the YAML check accepts passes.
    """
    check_shape(name, T, ["B", 4, 4], expected="(B,4,4)")
    T = T.to(torch.float64)
    bad_finite = ~torch.isfinite(T).flatten(1).all(1)
    R = T[:, :3, :3]
    eye = torch.eye(3, dtype=T.dtype, device=T.device)
    ortho = (R.transpose(-1, -2) @ R - eye).abs().flatten(1).amax(1) <= tol
    det = torch.linalg.det(R) > 0
    last = (T[:, 3] - torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=T.dtype, device=T.device)).abs().amax(1) <= 1e-9
    bad = bad_finite | ~(ortho & det & last)
    if bool(bad.any()):
        b = int(bad.nonzero()[0])
        what = "NaN or inf" if bool(bad_finite[b]) else "not a rigid transform (orthonormal rotation, last row 0 0 0 1)"
        raise ValueError(f"{name}: sequence {b}'s camera pose is {what}")
