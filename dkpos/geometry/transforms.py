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
