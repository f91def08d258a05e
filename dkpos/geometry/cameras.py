"""Named depth cameras with their depth models, camera files, and intrinsics recovered from a cloud.

Each preset is a :class:`~dkpos.geometry.camera.KinectV1` (pinhole intrinsics
in pixels for 640x480 images, and the depth model that turns the stored depth
values into metres). Intrinsics are ``fx, fy, cx, cy``:

- ``kinect_v1``: 594.21, 591.04, 339.31, 242.74 (Burrus), the paper's tan depth model (raw readings);
- ``primesense``: 525, 525, 319.5, 239.5 (the common default), the paper's depth model;
- ``tum``: 525, 525, 319.5, 239.5, TUM's metric depth (5000 units per metre);
- ``tum_fr1``: 517.306408, 516.469215, 318.643040, 255.313989, TUM's metric depth;
- ``tum_fr2``: 520.908620, 521.007327, 325.141442, 249.701764, TUM's metric depth;
- ``tum_fr3``: 535.4, 539.2, 320.1, 247.6, TUM's metric depth;
- ``nyu_v2``: 582.624, 582.691, 313.045, 238.444, NYU's ``351.3 / (1092.5 - raw)`` m (raw readings).

Where they come from:

- ``kinect_v1`` is :class:`KinectV1` ``()``, the camera the paper's pipeline and the simulator use.
- ``tum``: the intrinsics TUM RGB-D documents for its depth images, which the OpenNI driver
  registered to the colour camera with the factory calibration ("intrinsic_calibration" page of
  the benchmark); ``tum_fr1``..``tum_fr3`` are the colour cameras' calibrations TUM publishes per
  sensor (its file-format page rounds them to 0.1 px; fr1 and fr2 also have lens distortion, which
  a pinhole model leaves out).
- ``nyu_v2``: NYU Depth v2's own depth-camera calibration (its toolbox's ``camera_params.m``) and
  its raw-to-metres conversion, which Open3D's ``create_from_nyu_format`` also uses.

Cameras are selected by name (:func:`camera_preset`), from a YAML or JSON file
(:func:`load_camera`), or either (:func:`resolve_camera`). A camera file is a
mapping of :class:`KinectV1` fields, optionally on top of a preset::

    preset: tum_fr3          # optional: start from a preset, the keys below override it
    fx: 535.4
    fy: 539.2
    cx: 320.1
    cy: 247.6
    width: 640
    height: 480
    depth: tum               # a DepthModel preset name, or its fields:
    # depth: {kind: linear, a: 0.0002, b: 0.0, min_depth: 0.0, max_depth: .inf}

:func:`fit_intrinsics` recovers ``fx, fy, cx, cy`` from an organized point
cloud by least squares on ``u = fx x / z + cx`` and ``v = fy y / z + cy``
(how a PCD of a Kinect frame gives its camera).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType

import torch
from torch import Tensor

from dkpos._checks import check_shape
from dkpos.config import ConfigError, from_dict
from dkpos.geometry.camera import DepthModel, KinectV1

__all__ = ["CAMERA_PRESETS", "camera_preset", "load_camera", "resolve_camera", "fit_intrinsics", "IntrinsicsFit"]

_TUM = DepthModel.preset("tum")

#: Name -> camera (640x480), read-only. See the module doc for the sources.
CAMERA_PRESETS: Mapping[str, KinectV1] = MappingProxyType(
    {
        "kinect_v1": KinectV1(),
        "primesense": KinectV1.primesense_default(),
        "tum": dataclasses.replace(KinectV1.primesense_default(), depth=_TUM),
        "tum_fr1": KinectV1(fx=517.306408, fy=516.469215, cx=318.643040, cy=255.313989, depth=_TUM),
        "tum_fr2": KinectV1(fx=520.908620, fy=521.007327, cx=325.141442, cy=249.701764, depth=_TUM),
        "tum_fr3": KinectV1(fx=535.4, fy=539.2, cx=320.1, cy=247.6, depth=_TUM),
        "nyu_v2": KinectV1(
            fx=5.8262448167737955e02,
            fy=5.8269103270988637e02,
            cx=3.1304475870804731e02,
            cy=2.3844389626620386e02,
            depth=DepthModel.preset("nyu"),
        ),
    }
)

_DEPTH_PRESETS = ("paper", "magnenat", "burrus", "nyu", "tum")


def camera_preset(name: str) -> KinectV1:
    """The preset camera ``name`` (a key of :data:`CAMERA_PRESETS`).

    Raises:
        ValueError: an unknown name, listing the known ones.
    """
    cam = CAMERA_PRESETS.get(name) if isinstance(name, str) else None
    if cam is None:
        raise ValueError(f"camera: expected one of {', '.join(CAMERA_PRESETS)}, got {name!r}")
    return cam


def _camera_from_mapping(data: Mapping, where: str) -> KinectV1:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a mapping of camera fields, got {type(data).__name__}")
    data = dict(data)
    base = KinectV1()
    if "preset" in data:
        try:
            base = camera_preset(data.pop("preset"))
        except ValueError as e:
            raise ConfigError(f"{where}: preset: {e}") from None
    fields = dataclasses.asdict(base)
    depth = data.pop("depth", None)
    if isinstance(depth, str):
        if depth not in _DEPTH_PRESETS:
            raise ConfigError(
                f"{where}: depth: expected one of {', '.join(_DEPTH_PRESETS)} or a mapping, got {depth!r}"
            )
        fields["depth"] = dataclasses.asdict(DepthModel.preset(depth))
    elif isinstance(depth, Mapping):
        # a partial depth mapping refines the base camera's depth model, as a config would
        fields["depth"] = {**fields["depth"], **depth}
    elif depth is not None:
        raise ConfigError(f"{where}: depth: expected a preset name or a mapping, got {depth!r:.80}")
    fields.update(data)
    return from_dict(KinectV1, fields, prefix=where)


def load_camera(path: str | os.PathLike) -> KinectV1:
    """A camera from a YAML (``.yaml``/``.yml``) or JSON (``.json``) file (the format in the module doc).

    Raises:
        ConfigError: a missing or unreadable file, unknown keys or values out of range, naming the file
            and the key.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise ConfigError(f"{p}: cannot read the camera file ({e.strerror or e})") from None
    if p.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except ValueError as e:
            raise ConfigError(f"{p}: not valid JSON ({e})") from None
    else:
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise ConfigError(f"{p}: not valid YAML ({e})") from None
    return _camera_from_mapping(data, str(p))


def resolve_camera(spec: KinectV1 | str | os.PathLike | Mapping) -> KinectV1:
    """A camera from a :class:`KinectV1` (returned as is), a preset name, a camera file's path, or a mapping
    of camera fields (as in a file).

    Raises:
        ValueError: a string that is neither a preset name nor an existing file.
        ConfigError: a bad file or mapping.
    """
    if isinstance(spec, KinectV1):
        return spec
    if isinstance(spec, Mapping):
        return _camera_from_mapping(spec, "camera")
    if isinstance(spec, str) and spec in CAMERA_PRESETS:
        return CAMERA_PRESETS[spec]
    if isinstance(spec, (str, os.PathLike)):
        if Path(spec).is_file():
            return load_camera(spec)
        raise ValueError(f"camera: expected a preset name ({', '.join(CAMERA_PRESETS)}) or a camera file, got {spec!r}")
    raise TypeError(f"camera: expected a KinectV1, a preset name or a camera file, got {type(spec).__name__}")


@dataclasses.dataclass(frozen=True)
class IntrinsicsFit:
    """Intrinsics recovered from an organized cloud (pixels) and how well the pinhole model explains it.

    Attributes:
        fx, fy, cx, cy: the least-squares pinhole intrinsics.
        rms_px: ``(u, v)`` root-mean-square residual of the fit (pixels).
        points: the number of valid points used.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    rms_px: tuple[float, float]
    points: int

    def camera(self, width: int, height: int, depth: DepthModel | None = None) -> KinectV1:
        """A :class:`KinectV1` of these intrinsics for ``width x height`` images."""
        model = DepthModel.metric(1000.0) if depth is None else depth
        return KinectV1(fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy, width=width, height=height, depth=model)


def fit_intrinsics(points: Tensor, valid: Tensor | None = None) -> IntrinsicsFit:
    """Pinhole intrinsics of an organized cloud by least squares: ``u = fx x/z + cx``, ``v = fy y/z + cy``.

    Pixel ``(u, v)`` is the point's column and row (pixel centres at integers). Solved in float64 by the
    2x2 normal equations of each axis on the valid points (finite, ``z > 0``).

    Args:
        points: ``(H,W,3)`` camera-frame points (m), NaN where invalid.
        valid: ``(H,W)`` bool, the points to use (default: the finite ones).

    Returns:
        :class:`IntrinsicsFit`; ``fx``/``fy`` NaN when fewer than two distinct ``x/z`` (``y/z``) are seen.
    """
    check_shape("points", points, [None, None, 3], expected="(H,W,3)")
    if not points.is_floating_point():
        raise TypeError(f"points: expected a floating cloud (m), got {points.dtype}")
    H, W, _ = points.shape
    p = points.detach().to(torch.float64)
    ok = torch.isfinite(p).all(-1) & (p[..., 2] > 0)
    if valid is not None:
        check_shape("valid", valid, [H, W], expected=f"({H},{W})")
        ok = ok & valid.to(torch.bool)
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    q = p[ok]
    fits = []
    for ratio, pix in ((q[:, 0] / q[:, 2], u[ok]), (q[:, 1] / q[:, 2], v[ok])):
        n = ratio.numel()
        if n < 2:
            fits.append((math.nan, math.nan, math.nan))
            continue
        # centred least squares: the slope from the covariance, the offset from the means
        rm, pm = ratio.mean(), pix.mean()
        dr, dp = ratio - rm, pix - pm
        var = float((dr * dr).sum())
        if not var > 0:
            fits.append((math.nan, math.nan, math.nan))
            continue
        f = float((dr * dp).sum()) / var
        c = float(pm) - f * float(rm)
        rms = float(((pix - (f * ratio + c)) ** 2).mean().sqrt())
        fits.append((f, c, rms))
    (fx, cx, ru), (fy, cy, rv) = fits
    return IntrinsicsFit(fx, fy, cx, cy, (ru, rv), int(ok.sum()))
