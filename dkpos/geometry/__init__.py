"""Geometry: SE(3) transforms, the Kinect v1 camera model, point clouds, surfaces."""

from dkpos.geometry.camera import DepthModel, KinectV1, backproject, depth_to_raw, project, raw_to_depth
from dkpos.geometry.transforms import (
    axis_angle_to_matrix,
    compose,
    invert,
    make_transform,
    matrix_to_axis_angle,
    rot_x,
    rot_y,
    rot_z,
    rotation_part,
    skew,
    transform_points,
    translation,
    translation_part,
    vee,
)

__all__ = [
    "DepthModel",
    "KinectV1",
    "backproject",
    "depth_to_raw",
    "project",
    "raw_to_depth",
    "axis_angle_to_matrix",
    "compose",
    "invert",
    "make_transform",
    "matrix_to_axis_angle",
    "rot_x",
    "rot_y",
    "rot_z",
    "rotation_part",
    "skew",
    "transform_points",
    "translation",
    "translation_part",
    "vee",
]
