"""JSON (+ .npy) encoding of what a recording carries besides its frames:
camera model, ground-truth tensors, free-form meta.

Small finite tensors are stored inline in the JSON (``float`` values written
with ``repr``, so float32/float64 round-trip exactly); large or non-finite ones
go to ``.npy`` files beside it. Every decode error is a
:class:`~dkpos.io.errors.RecordingError` naming the file. A ``file`` entry is
an index entry like a frame: it stays inside the folder, names a regular
file, and its ``.npy`` header must agree with the entry and the file's length
before anything is allocated for it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from dkpos.geometry.camera import DepthModel, KinectV1
from dkpos.io._files import entry_path, open_regular, read_text
from dkpos.io.errors import RecordingError

#: Ground-truth keys indexed by frame (second dimension T), from ``dkpos.types.RGBDSequence``.
PER_FRAME_KEYS = frozenset({"q", "eec_base", "eec_px", "depth", "instance"})
#: Ground-truth keys that hold one value per sequence.
PER_SEQUENCE_KEYS = frozenset({"tc_base", "tc_px", "target_class", "T_base_cam"})

#: Tensors with more elements than this are written to .npy files rather than inline.
INLINE_LIMIT = 4096
#: Most dimensions, and largest dimension, of a stored tensor.
MAX_DIMS, MAX_DIM = 8, 1 << 31

_DTYPES: dict[str, torch.dtype] = {
    "bool": torch.bool,
    "uint8": torch.uint8,
    "int8": torch.int8,
    "int16": torch.int16,
    "int32": torch.int32,
    "int64": torch.int64,
    "float16": torch.float16,
    "bfloat16": torch.bfloat16,
    "float32": torch.float32,
    "float64": torch.float64,
}
_DTYPE_NAMES = {v: k for k, v in _DTYPES.items()}


_COMPACT = ("uint8", "int8", "uint16", "int16", "int32")
_TORCH_TO_NP = {
    torch.uint8: np.uint8,
    torch.int8: np.int8,
    torch.int16: np.int16,
    torch.int32: np.int32,
    torch.int64: np.int64,
}


def _compact_int_dtype(arr: np.ndarray) -> str | None:
    """The smallest integer dtype holding every value of an integer array, if smaller than its own."""
    if arr.dtype.kind not in "iu" or arr.size == 0:
        return None
    lo, hi = int(arr.min()), int(arr.max())
    for name in _COMPACT:
        info = np.iinfo(name)
        if info.min <= lo and hi <= info.max:
            return name if np.dtype(name).itemsize < arr.dtype.itemsize else None
    return None


def is_per_frame(key: str, value: Tensor, num_frames: int) -> bool:
    """Whether ground-truth tensor ``value`` ``(B,...)`` is indexed by frame.

    Known keys follow :class:`~dkpos.types.RGBDSequence`'s list; an unknown key
    counts as per-frame when its second dimension equals ``num_frames``.
    """
    if key in PER_FRAME_KEYS:
        return True
    if key in PER_SEQUENCE_KEYS:
        return False
    return value.dim() >= 2 and value.shape[1] == num_frames


def encode_tensor(x: Tensor, folder: Path, relname: str, inline_limit: int = INLINE_LIMIT) -> dict:
    """Describe tensor ``x`` for the JSON file; large or non-finite data go to ``folder/relname``."""
    x = x.detach().cpu()
    if x.dtype not in _DTYPE_NAMES:
        raise TypeError(f"{relname}: cannot store dtype {x.dtype}")
    entry: dict[str, Any] = {"dtype": _DTYPE_NAMES[x.dtype], "shape": list(x.shape)}
    finite = not x.is_floating_point() or bool(torch.isfinite(x).all())
    if x.numel() <= inline_limit and finite:
        flat = x.to(torch.float64) if x.dtype in (torch.float16, torch.bfloat16) else x
        entry["data"] = flat.reshape(-1).tolist()
    else:
        path = folder / relname
        path.parent.mkdir(parents=True, exist_ok=True)
        arr = (x.to(torch.float32) if x.dtype == torch.bfloat16 else x).numpy()
        small = _compact_int_dtype(arr)
        if small is not None:  # e.g. int64 instance ids 0..4: stored as uint8, restored on reading
            arr = arr.astype(small)
            entry["stored_dtype"] = small
        np.save(path, arr, allow_pickle=False)
        entry["file"] = relname
    return entry


def decode_tensor(entry: Any, folder: Path, where: str) -> Tensor:
    """Inverse of :func:`encode_tensor`; ``where`` names the JSON file and key for messages."""
    if not isinstance(entry, dict) or "dtype" not in entry or "shape" not in entry:
        raise RecordingError(f"{where}: expected {{'dtype', 'shape', 'data' or 'file'}}, got {entry!r:.80}")
    dtype = _DTYPES.get(entry["dtype"]) if isinstance(entry["dtype"], str) else None
    if dtype is None:
        raise RecordingError(f"{where}: unknown dtype {entry['dtype']!r}")
    shape = entry["shape"]
    if (
        not isinstance(shape, list)
        or len(shape) > MAX_DIMS
        or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s < MAX_DIM for s in shape)
    ):
        raise RecordingError(f"{where}: bad shape {shape!r:.100} (at most {MAX_DIMS} sizes, each in 0..{MAX_DIM - 1})")
    if "data" in entry:
        data = entry["data"]
        if not isinstance(data, list) or len(data) != math.prod(shape):
            raise RecordingError(f"{where}: expected {math.prod(shape)} values for shape {shape}")
        try:
            src = torch.tensor(data, dtype=torch.float64 if dtype in (torch.float16, torch.bfloat16) else dtype)
        except (TypeError, ValueError, RuntimeError) as e:
            raise RecordingError(f"{where}: bad values ({e})") from None
        return src.to(dtype).reshape(shape)
    if "file" in entry:
        path = entry_path(folder, entry["file"], f"{where} file")
        arr = _load_npy(path, folder, shape, where)
        stored = entry.get("stored_dtype")
        if stored is not None:
            if stored not in _COMPACT or str(arr.dtype) != stored:
                raise RecordingError(f"{path}: expected stored dtype {stored} (from {where}), got {arr.dtype}")
            if dtype.is_floating_point or dtype == torch.bool:
                raise RecordingError(f"{where}: stored_dtype given for non-integer dtype {entry['dtype']}")
            arr = arr.astype(_TORCH_TO_NP[dtype])
        t = torch.from_numpy(np.ascontiguousarray(arr))
        want = torch.float32 if dtype == torch.bfloat16 else dtype
        if t.dtype != want:
            raise RecordingError(f"{path}: expected dtype {entry['dtype']} (from {where}), got {t.dtype}")
        return t.to(dtype)
    raise RecordingError(f"{where}: neither 'data' nor 'file' given")


def _load_npy(path: Path, folder: Path, shape: list[int], where: str) -> np.ndarray:
    """A ``.npy`` file whose header says ``shape``, of a plain dtype, holding exactly its data."""
    try:
        with open_regular(path, folder) as f:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                file_shape, _, dtype = np.lib.format.read_array_header_1_0(f)
            elif version == (2, 0):
                file_shape, _, dtype = np.lib.format.read_array_header_2_0(f)
            else:
                raise ValueError(f"unsupported .npy version {version}")
            if list(file_shape) != shape:
                raise RecordingError(f"{path}: expected shape {shape} (from {where}), got {list(file_shape)}")
            if dtype.hasobject:
                raise ValueError("object arrays are not stored data")
            need = math.prod(shape) * dtype.itemsize
            have = os.fstat(f.fileno()).st_size - f.tell()
            if have != need:
                raise ValueError(f"{have} bytes of data, {need} expected for shape {shape} of {dtype}")
            f.seek(0)
            return np.load(f, allow_pickle=False)
    except FileNotFoundError:
        raise RecordingError(f"{path}: missing (named by {where})") from None
    except (OSError, ValueError, EOFError) as e:
        if isinstance(e, RecordingError):
            raise
        raise RecordingError(f"{path}: unreadable .npy ({getattr(e, 'strerror', None) or e})") from None


def _finite(value, key: str, where: str, positive: bool = False, integer: bool = False):
    ok = not isinstance(value, bool) and isinstance(value, int if integer else (int, float))
    ok = ok and math.isfinite(value) and (not positive or value > 0)
    if not ok:
        what = "an int >= 1" if integer else "a finite number > 0" if positive else "a finite number"
        raise RecordingError(f"{where}: camera {key} must be {what}, got {value!r:.80}")


def _check_camera(d: dict, depth: dict, where: str) -> None:
    """The manifest's camera fields: finite intrinsics, a positive size, a known depth model."""
    for key in ("fx", "fy"):
        if key in d:
            _finite(d[key], key, where, positive=True)
    for key in ("cx", "cy", "rgb_offset"):
        if key in d:
            _finite(d[key], key, where)
    for key in ("width", "height"):
        if key in d:
            _finite(d[key], key, where, positive=True, integer=True)
    if "kind" in depth and depth["kind"] not in ("tan", "inverse", "linear"):
        raise RecordingError(
            f"{where}: camera depth kind must be 'tan', 'inverse' or 'linear', got {depth['kind']!r:.80}"
        )
    if depth.get("max_depth") == _NO_LIMIT:
        depth["max_depth"] = math.inf
    for key in ("H", "K", "O", "L", "a", "b", "min_depth", "max_depth"):
        if key in depth and not (key == "max_depth" and depth[key] == math.inf):
            _finite(depth[key], f"depth {key}", where)
    lo, hi = depth.get("min_depth", DepthModel.min_depth), depth.get("max_depth", DepthModel.max_depth)
    if not 0 <= lo < hi:
        raise RecordingError(f"{where}: camera depth range must be 0 <= min_depth < max_depth, got {lo}, {hi}")


#: How a manifest writes a depth range without an upper limit (JSON has no infinity).
_NO_LIMIT = "inf"


def camera_to_dict(camera: KinectV1) -> dict:
    d = dataclasses.asdict(camera)
    if math.isinf(d["depth"]["max_depth"]):
        d["depth"]["max_depth"] = _NO_LIMIT
    return d


def camera_from_dict(d: Any, where: str) -> KinectV1:
    """A :class:`KinectV1` from its ``dataclasses.asdict`` form."""
    if not isinstance(d, dict):
        raise RecordingError(f"{where}: expected a mapping for the camera, got {d!r:.80}")
    d = dict(d)
    depth = d.pop("depth", {})
    if not isinstance(depth, dict):
        raise RecordingError(f"{where}: expected a mapping for camera.depth, got {depth!r:.80}")
    depth = dict(depth)
    _check_camera(d, depth, where)
    try:
        return KinectV1(**d, depth=DepthModel(**depth))
    except (TypeError, ValueError) as e:  # unknown keys, or values the camera's own checks refuse
        raise RecordingError(f"{where}: bad camera ({e})") from None


def jsonable(value: Any, folder: Path, relname: str) -> tuple[Any, bool]:
    """``(JSON form, ok)`` of a meta value; tensors are encoded like ground truth, unknown objects fail."""
    if value is None or isinstance(value, (bool, int, str)):
        return value, True
    if isinstance(value, float):
        return (value, True) if math.isfinite(value) else (repr(value), True)
    if isinstance(value, Path):
        return str(value), True
    if isinstance(value, Tensor):
        return {"__tensor__": encode_tensor(value, folder, relname + ".npy")}, True
    if isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
        return {"__tensor__": encode_tensor(torch.from_numpy(value.copy()), folder, relname + ".npy")}, True
    if isinstance(value, (list, tuple)):
        out = []
        for i, v in enumerate(value):
            j, ok = jsonable(v, folder, f"{relname}.{i}")
            if not ok:
                return None, False
            out.append(j)
        return out, True
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                return None, False
            j, ok = jsonable(v, folder, f"{relname}.{k}")
            if not ok:
                return None, False
            out[k] = j
        return out, True
    return None, False


def from_jsonable(value: Any, folder: Path, where: str) -> Any:
    if isinstance(value, dict):
        if set(value) == {"__tensor__"}:
            return decode_tensor(value["__tensor__"], folder, where)
        return {k: from_jsonable(v, folder, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list):
        return [from_jsonable(v, folder, f"{where}[{i}]") for i, v in enumerate(value)]
    return value


def write_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, allow_nan=False))
    tmp.replace(path)


def read_json(path: Path, root: Path | None = None) -> Any:
    """A JSON file (a regular file, inside ``root`` when given); every failure a :class:`RecordingError`."""
    text = read_text(path, root)
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise RecordingError(f"{path}: not valid JSON ({e})") from None
