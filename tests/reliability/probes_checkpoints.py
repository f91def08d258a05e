"""Probes of classifier checkpoints (section 4 of the reliability probe): ``Classifier.load`` refuses code, then
checks what ``torch.load(weights_only=True)`` returned against the checkpoint schema before it builds anything,
and names the file and the field at fault.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import pickle
import shutil
import tempfile
from pathlib import Path

from tests.reliability._probe import register


@functools.cache
def _root() -> Path:
    root = Path(tempfile.mkdtemp(prefix="dkpos-probes-ckpt-"))
    atexit.register(shutil.rmtree, root, True)
    return root


@functools.cache
def _good_payload_bytes() -> bytes:
    """The shipped model's file (the payload every damaged checkpoint below starts from)."""
    from dkpos.recognition.classifier import default_classifier_path

    return default_classifier_path().read_bytes()


def _good_payload() -> dict:
    import io

    import torch

    return torch.load(io.BytesIO(_good_payload_bytes()), weights_only=True)


def _save(name: str, payload) -> Path:
    import torch

    p = _root() / name
    torch.save(payload, p)
    return p


class _Marker:
    """Pickles as a call that creates ``path``: loading it must not run it."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self):
        return (open, (str(self.path), "w"))


@contextlib.contextmanager
def _no_classifier_built():
    """Fail the probe if a Classifier (and its layers) is constructed while the context is open."""
    from dkpos.recognition import classifier as mod

    original = mod.Classifier.__init__

    def refuse(self, *args, **kwargs):
        raise RuntimeError("a Classifier was built before the checkpoint was validated")

    mod.Classifier.__init__ = refuse
    try:
        yield
    finally:
        mod.Classifier.__init__ = original


def _load(path: Path, **kwargs):
    from dkpos.recognition import Classifier

    return Classifier.load(path, **kwargs)


def _load_unbuilt(path: Path):
    """``Classifier.load(path)``, failing the probe if a Classifier is built before the error."""
    with _no_classifier_built():
        return _load(path)


def _damaged(name: str, change) -> Path:
    payload = _good_payload()
    change(payload)
    return _save(name, payload)


# --------------------------------------------------------------------------- code in the file


@register("checkpoints", "torch zip holding a reducer", names="evil_torch.pt")
def _zip_reducer():
    marker = _root() / "zip_marker"
    path = _save("evil_torch.pt", {"format": "dkpos.recognition.Classifier", "x": _Marker(marker)})
    try:
        return _load(path)
    finally:
        if marker.exists():
            raise RuntimeError("loading the checkpoint ran code")


@register("checkpoints", "raw pickle holding a reducer", names="evil_raw.pt")
def _raw_reducer():
    marker = _root() / "raw_marker"
    path = _root() / "evil_raw.pt"
    path.write_bytes(pickle.dumps({"format": "dkpos.recognition.Classifier", "x": _Marker(marker)}, protocol=2))
    try:
        return _load(path)
    finally:
        if marker.exists():
            raise RuntimeError("loading the checkpoint ran code")


# --------------------------------------------------------------------------- not a checkpoint file


@register("checkpoints", "empty file", names="empty.pt")
def _empty():
    path = _root() / "empty.pt"
    path.write_bytes(b"")
    return _load(path)


@register("checkpoints", "missing path", names="absent.pt")
def _missing():
    return _load(_root() / "absent.pt")


@register("checkpoints", "a directory", names="not a file")
def _directory():
    path = _root() / "folder.pt"
    path.mkdir(exist_ok=True)
    return _load(path)


@register("checkpoints", "a file far larger than any classifier", names="huge.pt")
def _huge():
    path = _root() / "huge.pt"
    with open(path, "wb") as f:  # sparse: no disk is used
        f.truncate(1 << 30)
    return _load(path)


@register("checkpoints", "payload is a list", names="list.pt")
def _list_payload():
    return _load(_save("list.pt", [1, 2, 3]))


# --------------------------------------------------------------------------- top-level fields


@register("checkpoints", "no spec", names="spec")
def _no_spec():
    return _load_unbuilt(_damaged("nospec.pt", lambda p: p.pop("spec")))


@register("checkpoints", "no state_dict", names="state_dict")
def _no_state():
    return _load_unbuilt(_damaged("nostate.pt", lambda p: p.pop("state_dict")))


@register("checkpoints", "no state key", names="net.layers.0.weight")
def _no_state_key():
    return _load_unbuilt(_damaged("nokey.pt", lambda p: p["state_dict"].pop("net.layers.0.weight")))


@register("checkpoints", "an unknown state key", names="net.layers.9.weight")
def _extra_state_key():
    import torch

    return _load_unbuilt(
        _damaged("extrakey.pt", lambda p: p["state_dict"].__setitem__("net.layers.9.weight", torch.zeros(2)))
    )


@register("checkpoints", "version 'x'", names="version")
def _version_str():
    return _load_unbuilt(_damaged("version_x.pt", lambda p: p.__setitem__("version", "x")))


@register("checkpoints", "version True", names="version")
def _version_bool():
    return _load_unbuilt(_damaged("version_bool.pt", lambda p: p.__setitem__("version", True)))


@register("checkpoints", "version 0", names="version")
def _version_zero():
    return _load_unbuilt(_damaged("version_0.pt", lambda p: p.__setitem__("version", 0)))


@register("checkpoints", "version 99 (newer)", names="version")
def _version_newer():
    return _load_unbuilt(_damaged("version_99.pt", lambda p: p.__setitem__("version", 99)))


@register("checkpoints", "an unknown top-level key", names="extra")
def _extra_top():
    return _load_unbuilt(_damaged("extra_top.pt", lambda p: p.__setitem__("extra", 1)))


@register("checkpoints", "metadata not a mapping", names="metadata")
def _metadata_list():
    return _load_unbuilt(_damaged("meta_list.pt", lambda p: p.__setitem__("metadata", [1, 2])))


# --------------------------------------------------------------------------- the spec


@register("checkpoints", "an unknown spec key", names="bogus_kw")
def _spec_unknown():
    return _load_unbuilt(_damaged("bogus.pt", lambda p: p["spec"].__setitem__("bogus_kw", 1)))


@register("checkpoints", "a missing spec key", names="spec.transfer")
def _spec_missing():
    return _load_unbuilt(_damaged("notransfer.pt", lambda p: p["spec"].pop("transfer")))


@register("checkpoints", "spec.sizes [7,200000,200000,3]", names="spec.sizes")
def _spec_huge():
    return _load_unbuilt(_damaged("huge_sizes.pt", lambda p: p["spec"].__setitem__("sizes", [7, 200000, 200000, 3])))


@register("checkpoints", "spec.sizes of strings", names="spec.sizes")
def _spec_sizes_str():
    return _load_unbuilt(_damaged("sizes_str.pt", lambda p: p["spec"].__setitem__("sizes", ["7", "20", "3", "3"])))


@register("checkpoints", "spec.sizes [7, 0, 3, 3]", names="spec.sizes")
def _spec_sizes_zero():
    return _load_unbuilt(_damaged("sizes_zero.pt", lambda p: p["spec"].__setitem__("sizes", [7, 0, 3, 3])))


@register("checkpoints", "spec.sizes disagreeing with the weights", names="net.layers.0.weight")
def _spec_sizes_mismatch():
    return _load_unbuilt(_damaged("sizes_other.pt", lambda p: p["spec"].__setitem__("sizes", [7, 21, 3, 3])))


@register("checkpoints", "spec.transfer of the wrong length", names="spec.transfer")
def _spec_transfer_len():
    return _load_unbuilt(_damaged("transfer_len.pt", lambda p: p["spec"].__setitem__("transfer", ["logsig"])))


@register("checkpoints", "spec.transfer unknown function", names="spec.transfer")
def _spec_transfer_name():
    return _load_unbuilt(
        _damaged("transfer_name.pt", lambda p: p["spec"].__setitem__("transfer", ["relu", "purelin", "purelin"]))
    )


@register("checkpoints", "spec.class_values NaN", names="spec.class_values")
def _spec_values_nan():
    return _load_unbuilt(
        _damaged("values_nan.pt", lambda p: p["spec"].__setitem__("class_values", [0.1, float("nan"), 1.0]))
    )


@register("checkpoints", "spec.min_score 5", names="spec.min_score")
def _spec_min_score():
    return _load_unbuilt(_damaged("min_score.pt", lambda p: p["spec"].__setitem__("min_score", 5.0)))


@register("checkpoints", "spec.class_names not strings", names="spec.class_names")
def _spec_names():
    return _load_unbuilt(_damaged("names.pt", lambda p: p["spec"].__setitem__("class_names", [1, 2, 3])))


@register("checkpoints", "spec.coding unknown", names="spec.coding")
def _spec_coding():
    return _load_unbuilt(_damaged("coding.pt", lambda p: p["spec"].__setitem__("coding", "gray")))


# --------------------------------------------------------------------------- the tensors


@register("checkpoints", "a weight of the wrong shape", names="net.layers.1.weight")
def _tensor_shape():
    import torch

    return _load_unbuilt(
        _damaged("shape.pt", lambda p: p["state_dict"].__setitem__("net.layers.1.weight", torch.zeros(3, 21)))
    )


@register("checkpoints", "an integer weight", names="net.layers.0.bias")
def _tensor_dtype():
    import torch

    bias = torch.zeros(20, dtype=torch.int64)
    return _load_unbuilt(_damaged("dtype.pt", lambda p: p["state_dict"].__setitem__("net.layers.0.bias", bias)))


@register("checkpoints", "a NaN weight", names="net.layers.2.weight")
def _tensor_nan():
    def change(p):
        p["state_dict"]["net.layers.2.weight"][0, 0] = float("nan")

    return _load_unbuilt(_damaged("nan.pt", change))


@register("checkpoints", "a state value that is not a tensor", names="scaler.gain")
def _tensor_list():
    return _load_unbuilt(_damaged("list_state.pt", lambda p: p["state_dict"].__setitem__("scaler.gain", [1.0] * 7)))


# --------------------------------------------------------------------------- what must keep working


@register("checkpoints", "the shipped model loads bit for bit", ok=lambda same: same is True)
def _shipped():
    import torch

    from dkpos.recognition import load_default_classifier

    clf = load_default_classifier()
    raw = _good_payload()
    state = clf.state_dict()
    return (
        set(state) == set(raw["state_dict"])
        and all(torch.equal(state[k], v) and state[k].dtype == v.dtype for k, v in raw["state_dict"].items())
        and clf.spec() == raw["spec"]
        and clf.metadata == raw["metadata"]
    )


@register("checkpoints", "save then load round-trips", ok=lambda same: same is True)
def _round_trip():
    import torch

    from dkpos.recognition import Classifier, load_default_classifier

    clf = load_default_classifier()
    again = Classifier.load(clf.save(_root() / "again.pt"))
    return all(torch.equal(a, b) for a, b in zip(clf.state_dict().values(), again.state_dict().values()))
