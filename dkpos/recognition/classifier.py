"""The trained shape classifier: scaler + BP net + output coding, its checkpoint, and the shipped default.

Inference API (what the pipeline uses)::

    clf = load_default_classifier()          # the shipped paper-mode model (7 shape features) and its scaler
    out = clf.classify(features)             # features (B,7) -> Decision(label, score, recognised)
    out = clf.classify_masks(masks)          # masks (B,1,H,W) -> the same, features by dkpos.vision
    outputs = clf(features)                  # (B,3) raw net outputs, differentiable

    rgbd = load_rgbd_classifier()            # dkpos.recognition.rgbd: the RGB-D features of the target cluster
    out = rgbd.classify_target(mask, cloud, up, support)

A classifier's ``feature_set`` (recorded in its checkpoint's metadata) names the features its net reads:
``"paper"`` (:data:`dkpos.vision.FEATURE_NAMES`, from the mask) or ``"rgbd"``
(:data:`dkpos.recognition.features3d.RGBD_FEATURE_NAMES`, from the cluster's organized cloud, its mask and
the support plane); :meth:`Classifier.extract_features` computes the right ones.

``label`` indexes :data:`dkpos.types.TARGET_CLASSES` (cylinder, box,
sphere); a sample that is not recognised (score under ``min_score``, or an
invalid mask) comes back with ``recognised`` False (and label -1 where the
features are invalid), never as an exception.
"""

from __future__ import annotations

import io
import math
import pickle
import warnings
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import torch
from torch import Tensor, nn

from dkpos._checks import check_finite, check_floating, check_shape, check_tensor
from dkpos.config import from_dict
from dkpos.errors import CheckpointError, CheckpointNotFoundError
from dkpos.recognition import fingerprint
from dkpos.recognition.bpnet import TRANSFER_FUNCTIONS, BPNet
from dkpos.recognition.coding import PAPER_CLASS_VALUES, Decision, OutputCoding
from dkpos.recognition.features3d import FEATURE_SETS as _RGBD_SETS
from dkpos.recognition.features3d import rgbd_features
from dkpos.recognition.scaling import MinMaxScaler, NotFittedError
from dkpos.types import TARGET_CLASSES
from dkpos.vision import FEATURE_NAMES, shape_features
from dkpos.vision.config import SegmentConfig

__all__ = [
    "Classifier",
    "FEATURE_SETS",
    "load_default_classifier",
    "default_classifier_path",
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "UntrainedCheckpointError",
    "check_payload",
]

CHECKPOINT_FORMAT = "dkpos.recognition.Classifier"
CHECKPOINT_VERSION = 1
DEFAULT_MODEL_NAME = "default_classifier.pt"

#: Feature set -> the names of the features a net of that set reads, in its input order.
FEATURE_SETS: dict[str, tuple[str, ...]] = {"paper": FEATURE_NAMES, **_RGBD_SETS}

# Bounds of a checkpoint, checked before anything is built from it (the paper's net, 7-20-3-3, is ~10 kB):
# a file is read only up to MAX_CHECKPOINT_BYTES, and its spec may not ask for more than these.
MAX_CHECKPOINT_BYTES = 64 << 20
MAX_LAYERS = 16
MAX_UNITS = 4096  # per layer, inputs included
MAX_PARAMETERS = 1 << 22  # weights and biases of all layers (32 MiB in float64)
MAX_CLASSES = 64
_PAYLOAD_KEYS = ("format", "version", "spec", "state_dict")  # and the optional "metadata"
_SPEC_KEYS = ("sizes", "transfer", "init", "coding", "class_values", "min_score", "class_names")


class UntrainedCheckpointError(CheckpointError, NotFittedError):
    """The checkpoint holds a classifier that was never trained (also a :class:`NotFittedError`)."""


class Classifier(nn.Module):
    """Min-max scaling, then the BP network, then the decision rule of the output coding.

    Args:
        sizes, transfer, init: the :class:`BPNet` topology (paper: 7-20-3-3,
            logsig/purelin/purelin, Nguyen-Widrow).
        coding: ``"paper"`` (targets 0.1 / 0.2 / 1.0 on every output) or ``"onehot"``.
        class_values: the paper coding's class values.
        min_score: score needed to count as recognised (see :mod:`dkpos.recognition.coding`).
        class_names: the class names, in label order (default ``TARGET_CLASSES``).
        generator, dtype: for the net's initialisation.
        feature_set: which features the net reads (:data:`FEATURE_SETS`: ``"paper"``, the 7 shape
            features; ``"rgbd"``, the RGB-D features); ``sizes[0]`` must be their number. Saved in the
            checkpoint's metadata.
    """

    def __init__(
        self,
        sizes: Sequence[int] = (7, 20, 3, 3),
        transfer: Sequence[str] = ("logsig", "purelin", "purelin"),
        init: Literal["nguyen-widrow", "torch"] = "nguyen-widrow",
        coding: Literal["paper", "onehot"] = "paper",
        class_values: Sequence[float] = PAPER_CLASS_VALUES,
        min_score: float = 0.5,
        class_names: Sequence[str] = TARGET_CLASSES,
        generator: torch.Generator | None = None,
        dtype: torch.dtype | None = None,
        feature_set: str = "paper",
    ):
        super().__init__()
        if feature_set not in FEATURE_SETS:
            raise ValueError(f"feature_set: expected one of {sorted(FEATURE_SETS)}, got {feature_set!r}")
        if sizes[0] != len(FEATURE_SETS[feature_set]):
            raise ValueError(
                f"sizes: the {feature_set!r} features are {len(FEATURE_SETS[feature_set])} inputs, "
                f"got sizes[0] = {sizes[0]}"
            )
        self.feature_set = feature_set
        if len(class_names) != len(class_values):
            raise ValueError(
                f"class_names: expected one name per class value ({len(class_values)}), got {len(class_names)}"
            )
        self.scaler = MinMaxScaler(sizes[0], 0.0, 1.0)
        self.net = BPNet(sizes, transfer, init=init, input_range=(0.0, 1.0), generator=generator, dtype=dtype)
        self.coding = OutputCoding(coding, sizes[-1], class_values, min_score)
        self.class_names = tuple(str(c) for c in class_names)
        self.register_buffer("trained", torch.tensor(False))
        #: free-form provenance saved with the checkpoint (seed, epochs, final MSE, ...)
        self.metadata: dict[str, Any] = {}

    # -- configuration -----------------------------------------------------------------------------------------------
    @property
    def num_features(self) -> int:
        return self.net.num_inputs

    @property
    def is_trained(self) -> bool:
        return bool(self.trained)

    @property
    def feature_names(self) -> tuple[str, ...]:
        """The names of the net's inputs, in order (:data:`FEATURE_SETS` of :attr:`feature_set`)."""
        return FEATURE_SETS[self.feature_set]

    def spec(self) -> dict[str, Any]:
        """The constructor arguments (JSON/YAML-able), saved in the checkpoint."""
        return {
            "sizes": list(self.net.sizes),
            "transfer": list(self.net.transfer),
            "init": self.net.init,
            "coding": self.coding.kind,
            "class_values": [float(v) for v in self.coding.class_values.tolist()],
            "min_score": self.coding.min_score,
            "class_names": list(self.class_names),
        }

    def extra_repr(self) -> str:
        return f"classes={self.class_names}, features={self.feature_set!r}, trained={self.is_trained}"

    # -- computation -------------------------------------------------------------------------------------------------
    def _features(self, features: object, valid: Tensor | None = None) -> Tensor:
        check_shape("features", features, ("B", self.num_features), expected=f"(B,{self.num_features})")
        check_floating("features", features)
        if valid is None:
            check_finite("features", features)
        return features

    def forward(self, features: Tensor) -> Tensor:
        """Net outputs ``(B, n_out)`` of raw (unscaled) ``features (B,F)``; differentiable.

        The features are cast to the parameters' dtype. Works before
        training only if the scaler is fitted (training uses it that way).
        """
        features = self._features(features)
        dtype = self.net.layers[0].weight.dtype
        return self.net(self.scaler(features.to(dtype)))

    def fit_scaler(self, features: Tensor) -> Classifier:
        """Fit the min-max scaler on training ``features (N,F)``; returns ``self``."""
        self.scaler.fit(self._features(features))
        return self

    def _require_trained(self) -> None:
        if not self.is_trained:
            raise NotFittedError(
                "Classifier: untrained; train it (`dkpos train-classifier`), load a checkpoint "
                "(Classifier.load) or use load_default_classifier()"
            )

    @torch.no_grad()
    def classify(self, features: Tensor, valid: Tensor | None = None) -> Decision:
        """Class, score and recognised flag of raw ``features (B,F)``.

        Args:
            features: ``(B,F)`` floating, finite where valid.
            valid: optional ``(B,)`` bool; invalid rows (may hold NaN) come back
                with label -1, score 0, recognised False.

        Returns:
            :class:`Decision`: ``label (B,)`` int64 into ``class_names``,
            ``score (B,)`` in [0,1] (features' dtype), ``recognised (B,)`` bool.

        Raises:
            ValueError/TypeError: wrong shape, non-float or NaN features;
            NotFittedError (a ValueError) for an untrained classifier.
        """
        features = self._features(features, valid)
        if valid is not None:
            check_shape("valid", valid, (features.shape[0],), expected=f"({features.shape[0]},)")
            if valid.dtype != torch.bool:
                raise TypeError(f"valid: expected a bool tensor, got {valid.dtype}")
            if not bool(torch.isfinite(features[valid]).all()):
                raise ValueError("features: expected finite values in the rows marked valid, got NaN or inf")
        self._require_trained()
        safe = features if valid is None else torch.where(valid[:, None], features, torch.zeros_like(features))
        outputs = self.forward(safe).to(features.dtype)
        d = self.coding.decide(outputs, valid)
        return d

    @torch.no_grad()
    def classify_masks(self, masks: Tensor) -> Decision:
        """Classify target masks ``(B,1,H,W)`` (bool, or float in [0,1]); features by ``dkpos.vision.shape_features``.

        An empty or degenerate mask (no valid features) comes back not recognised. Paper-mode
        classifiers only (an ``"rgbd"`` one needs the cloud: :meth:`classify_target`).
        """
        check_shape("masks", check_tensor("masks", masks), ("B", 1, "H", "W"), expected="(B,1,H,W)")
        if self.feature_set != "paper":
            raise ValueError(
                f"classify_masks: this classifier reads the {self.feature_set!r} features, which need the "
                "target's cloud; use classify_target(mask, cloud, up, support)"
            )
        self._require_trained()
        features, valid = shape_features(masks)
        dtype = features.dtype if features.is_floating_point() else torch.float32
        return self.classify(features.to(dtype), valid.to(torch.bool))

    @torch.no_grad()
    def extract_features(
        self,
        mask: Tensor,
        cloud: Tensor | None = None,
        up: Tensor | None = None,
        support: Tensor | None = None,
        dtype: torch.dtype | None = None,
    ) -> tuple[Tensor, Tensor]:
        """The features this classifier's net reads (its :attr:`feature_set`), of target clusters.

        Args:
            mask: ``(B,1,H,W)`` bool, the target's region / cluster.
            cloud: ``(B,H,W,3)`` organized camera-frame cloud (m, NaN without a reading) of the same
                pixels; needed by the ``"rgbd"`` set, ignored by ``"paper"``.
            up: ``(3,)`` or ``(B,3)`` the support plane's upward normal in the camera frame (``"rgbd"``).
            support: ``(B,)`` the plane's height along the unit ``up`` (m), or None / NaN for unknown.
            dtype: ``"rgbd"``: the dtype the features are computed in (default the cloud's; the clusters are
                cut out before the conversion).

        Returns:
            ``(features (B,F), valid (B,) bool)``.
        """
        check_shape("mask", check_tensor("mask", mask), ("B", 1, "H", "W"), expected="(B,1,H,W)")
        if self.feature_set == "paper":
            f, v = shape_features(mask)
            return f.to(f.dtype if f.is_floating_point() else torch.float32), v.to(torch.bool)
        if cloud is None or up is None:
            raise ValueError(f"cloud, up: the {self.feature_set!r} features need the target's cloud and the plane")
        return rgbd_features(cloud, mask, check_tensor("up", up), support, dtype=dtype)

    @torch.no_grad()
    def classify_target(
        self, mask: Tensor, cloud: Tensor | None = None, up: Tensor | None = None, support: Tensor | None = None
    ) -> Decision:
        """Classify target clusters from what :meth:`extract_features` needs; see :meth:`classify`.

        A cluster without valid features (too few points with a reading, an empty mask) comes back
        not recognised (label -1).
        """
        self._require_trained()
        features, valid = self.extract_features(mask, cloud, up, support)
        return self.classify(features, valid)

    def class_value(self, features: Tensor) -> Tensor:
        """The per-sample classification value ``(B,)`` of Figure 11 (mean output for the paper coding)."""
        return self.coding.value(self.forward(features))

    # -- persistence -------------------------------------------------------------------------------------------------
    def save(self, path: str | Path, metadata: Mapping[str, Any] | None = None) -> Path:
        """Write the classifier (spec, weights, scaler, metadata) to ``path`` (torch.save); returns the path.

        The file is written deterministically: same weights and metadata, same
        bytes, whatever the file name.
        """
        path = Path(path)
        meta = dict(self.metadata)
        if metadata:
            meta.update(metadata)
        meta["feature_set"] = self.feature_set
        state = {k: v.detach().cpu().clone() for k, v in self.state_dict().items()}
        payload = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "spec": self.spec(),
            "state_dict": state,
            "metadata": meta,
        }
        path.parent.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()  # the zip's inner folder is then "archive", not the file's stem: bytes independent of path
        torch.save(_unshared(payload), buf)
        path.write_bytes(buf.getvalue())
        return path

    @classmethod
    def load(
        cls, path: str | Path, map_location: str | torch.device = "cpu", require_trained: bool = True
    ) -> Classifier:
        """Read a checkpoint written by :meth:`save`.

        ``torch.load(weights_only=True)`` refuses any file that holds code or objects other than tensors
        and plain data; what it returns is then checked against the checkpoint schema (its fields and their
        types, the spec's sizes within :data:`MAX_UNITS` / :data:`MAX_PARAMETERS`, each tensor's dtype and
        shape against the spec, finite values) before anything is built from it.

        Raises:
            CheckpointNotFoundError: ``path`` does not exist or is not a file (a ``FileNotFoundError``).
            CheckpointError: larger than :data:`MAX_CHECKPOINT_BYTES`, not a readable torch checkpoint,
                code in the file, not a dkpos classifier checkpoint, a newer format, or a field that does
                not match the schema; the message names the file and the field.
            UntrainedCheckpointError: the checkpoint holds an untrained classifier (unless
                ``require_trained=False``; a :class:`NotFittedError`).
        """
        path = Path(path)
        where = f"checkpoint {str(path)!r}"
        if not path.exists():
            raise CheckpointNotFoundError(f"{where} does not exist (train one with `dkpos train-classifier`)")
        if not path.is_file():
            raise CheckpointNotFoundError(f"{where} is not a file")
        try:
            with path.open("rb") as f:
                data = f.read(MAX_CHECKPOINT_BYTES + 1)
        except OSError as e:
            raise CheckpointError(f"{where} cannot be read ({e})") from e
        if len(data) > MAX_CHECKPOINT_BYTES:
            raise CheckpointError(
                f"{where} is larger than {MAX_CHECKPOINT_BYTES >> 20} MiB; a classifier checkpoint is a few kB"
            )
        try:
            payload = torch.load(io.BytesIO(data), map_location=map_location, weights_only=True)
        except Exception as e:  # zip / pickle errors, or the weights-only unpickler refusing a global
            reason = _unpickler_reason(e) if isinstance(e, pickle.UnpicklingError) else _first_line(e)
            if "global" in reason.lower():  # a function or class to call: code, or objects that are not data
                raise CheckpointError(
                    f"{where} is refused: it holds objects other than tensors and plain data ({reason})"
                ) from None
            raise CheckpointError(f"{where} is not a readable torch checkpoint ({reason})") from None
        return cls.from_payload(payload, require_trained=require_trained, source=str(path))

    @classmethod
    def from_payload(
        cls, payload: Mapping[str, Any], require_trained: bool = True, source: str = "payload"
    ) -> Classifier:
        """Build from the dict :meth:`save` writes (``format``, ``version``, ``spec``, ``state_dict``, ``metadata``).

        The payload is checked against the checkpoint schema first (see :meth:`load`).

        Raises:
            CheckpointError: naming ``source`` and the field that does not match the schema.
            UntrainedCheckpointError: an untrained classifier (unless ``require_trained=False``).
        """
        check_payload(payload, source)
        spec = dict(payload["spec"])
        state = payload["state_dict"]
        dtype = state["net.layers.0.weight"].dtype
        clf = cls(**spec, dtype=dtype, feature_set=payload.get("metadata", {}).get("feature_set", "paper"))
        clf.load_state_dict(state)
        clf.metadata = dict(payload.get("metadata", {}))
        if require_trained and not clf.is_trained:
            raise UntrainedCheckpointError(f"checkpoint {source!r} holds an untrained classifier")
        return clf


def _first_line(e: BaseException) -> str:
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return lines[0] if lines else type(e).__name__


def _unpickler_reason(e: BaseException) -> str:
    """What torch's weights-only unpickler refused, in one line (without its advice to load the file unsafely)."""
    text = " ".join(str(e).split())
    marker = "WeightsUnpickler error:"
    if marker in text:
        reason = text.split(marker, 1)[1].split("Check the documentation", 1)[0].strip()
        return reason or _first_line(e)
    return _first_line(e)


class _Said(str):
    """A description of what was found, shown as is in an error (not quoted as a value)."""

    def __repr__(self) -> str:
        return str(self)


def _expected_state(spec: Mapping[str, Any]) -> dict[str, tuple[tuple[int, ...], str]]:
    """The state dict a classifier of ``spec`` has: name -> (shape, "float" or "bool"), without building it."""
    sizes, k = list(spec["sizes"]), len(spec["class_values"])
    out: dict[str, tuple[tuple[int, ...], str]] = {
        "trained": ((), "bool"),
        "scaler.xoffset": ((sizes[0],), "float"),
        "scaler.gain": ((sizes[0],), "float"),
        "scaler.fitted": ((), "bool"),
    }
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        out[f"net.layers.{i}.weight"] = ((b, a), "float")
        out[f"net.layers.{i}.bias"] = ((b,), "float")
    out["coding.codes"] = ((k, sizes[-1]), "float")
    out["coding.class_values"] = ((k,), "float")
    out["coding.half_gap"] = ((k,), "float")
    return out


def check_payload(payload: Any, source: str = "payload") -> None:
    """Check a checkpoint payload against the schema :meth:`Classifier.save` writes; builds nothing.

    Fields: ``format`` (:data:`CHECKPOINT_FORMAT`), ``version`` (an int in ``[1, CHECKPOINT_VERSION]``),
    ``spec`` (exactly the constructor arguments of :meth:`Classifier.spec`, sizes within the module's
    bounds), ``state_dict`` (exactly the tensors that spec implies, dense, of their dtype and shape, finite)
    and an optional ``metadata`` mapping with string keys.

    Raises:
        CheckpointError: ``"checkpoint '<source>': <field>: expected ..., got ..."``.
    """

    def fail(fld: str, expected: str, got: Any) -> CheckpointError:
        text = repr(got)
        text = text if len(text) <= 120 else text[:117] + "..."
        return CheckpointError(f"checkpoint {source!r}: {fld}: expected {expected}, got {text}")

    def is_int(v: Any) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)

    def is_real(v: Any) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    if not isinstance(payload, Mapping) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"checkpoint {source!r} is not a {CHECKPOINT_FORMAT} checkpoint")
    for key in payload:
        if key not in _PAYLOAD_KEYS and key != "metadata":
            raise fail(str(key), f"only the fields {', '.join(_PAYLOAD_KEYS)}, metadata", _Said("an unknown field"))
    for key in _PAYLOAD_KEYS:
        if key not in payload:
            raise fail(key, "a field of every checkpoint", _Said("nothing (missing)"))
    version = payload["version"]
    if not is_int(version) or version < 1:
        raise fail("version", "an int >= 1", version)
    if version > CHECKPOINT_VERSION:
        raise fail("version", f"a format version this dkpos reads (up to {CHECKPOINT_VERSION})", version)
    metadata = payload.get("metadata", {})
    if not isinstance(metadata, Mapping) or not all(isinstance(k, str) for k in metadata):
        raise fail("metadata", "a mapping with string keys", _Said(type(metadata).__name__))
    feature_set = metadata.get("feature_set", "paper")
    if not isinstance(feature_set, str) or feature_set not in FEATURE_SETS:
        raise fail("metadata.feature_set", f"one of {sorted(FEATURE_SETS)}", feature_set)

    spec = payload["spec"]
    if not isinstance(spec, Mapping):
        raise fail("spec", "a mapping of the classifier's constructor arguments", _Said(type(spec).__name__))
    for key in spec:
        if key not in _SPEC_KEYS:
            raise fail(f"spec.{key}", f"one of the fields {', '.join(_SPEC_KEYS)}", _Said("an unknown field"))
    for key in _SPEC_KEYS:
        if key not in spec:
            raise fail(f"spec.{key}", "a field of every classifier spec", _Said("nothing (missing)"))
    sizes = spec["sizes"]
    if not isinstance(sizes, (list, tuple)) or not 2 <= len(sizes) <= MAX_LAYERS + 1:
        raise fail("spec.sizes", f"a list of 2 to {MAX_LAYERS + 1} layer sizes", sizes)
    if not all(is_int(n) and 1 <= n <= MAX_UNITS for n in sizes):
        raise fail("spec.sizes", f"ints in [1, {MAX_UNITS}]", sizes)
    if sizes[0] != len(FEATURE_SETS[feature_set]):
        raise fail("spec.sizes", f"{len(FEATURE_SETS[feature_set])} inputs (the {feature_set!r} features)", sizes)
    parameters = sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:]))
    if parameters > MAX_PARAMETERS:
        raise fail("spec.sizes", f"at most {MAX_PARAMETERS} weights and biases", _Said(f"{sizes} ({parameters})"))
    transfer = spec["transfer"]
    if not isinstance(transfer, (list, tuple)) or len(transfer) != len(sizes) - 1:
        raise fail("spec.transfer", f"{len(sizes) - 1} names (one per layer of spec.sizes)", transfer)
    if not all(isinstance(t, str) and t in TRANSFER_FUNCTIONS for t in transfer):
        raise fail("spec.transfer", f"names among {sorted(TRANSFER_FUNCTIONS)}", transfer)
    if spec["init"] not in ("nguyen-widrow", "torch"):
        raise fail("spec.init", "'nguyen-widrow' or 'torch'", spec["init"])
    if spec["coding"] not in ("paper", "onehot"):
        raise fail("spec.coding", "'paper' or 'onehot'", spec["coding"])
    values = spec["class_values"]
    if not isinstance(values, (list, tuple)) or not 2 <= len(values) <= MAX_CLASSES:
        raise fail("spec.class_values", f"a list of 2 to {MAX_CLASSES} class values", values)
    if not all(is_real(v) for v in values) or len({float(v) for v in values}) != len(values):
        raise fail("spec.class_values", "distinct finite numbers", values)
    if spec["coding"] == "onehot" and sizes[-1] != len(values):
        raise fail("spec.sizes", f"{len(values)} outputs for the one-hot coding of {len(values)} classes", sizes)
    if not is_real(spec["min_score"]) or not 0 <= spec["min_score"] <= 1:
        raise fail("spec.min_score", "a number in [0, 1]", spec["min_score"])
    names = spec["class_names"]
    if not isinstance(names, (list, tuple)) or len(names) != len(values):
        raise fail("spec.class_names", f"{len(values)} names (one per class value)", names)
    if not all(isinstance(n, str) and 0 < len(n) <= 100 for n in names):
        raise fail("spec.class_names", "non-empty strings", names)

    state = payload["state_dict"]
    if not isinstance(state, Mapping):
        raise fail("state_dict", "a mapping of tensor names to tensors", _Said(type(state).__name__))
    expected = _expected_state(spec)
    for key in state:
        if key not in expected:
            raise fail(f"state_dict.{key}", f"only the tensors of spec.sizes {list(sizes)}", _Said("an unknown tensor"))
    net_dtype = None
    for key, (shape, kind) in expected.items():
        if key not in state:
            raise fail(f"state_dict.{key}", f"a tensor of shape {shape} (spec.sizes {list(sizes)})", _Said("nothing"))
        t = state[key]
        if not isinstance(t, Tensor) or t.layout != torch.strided or t.is_quantized:
            raise fail(f"state_dict.{key}", "a dense tensor", _Said(type(t).__name__))
        if tuple(t.shape) != shape:
            raise fail(f"state_dict.{key}", f"shape {shape} (spec.sizes {list(sizes)})", tuple(t.shape))
        if kind == "bool":
            if t.dtype != torch.bool:
                raise fail(f"state_dict.{key}", "a torch.bool tensor", t.dtype)
            continue
        if t.dtype not in (torch.float32, torch.float64):
            raise fail(f"state_dict.{key}", "a torch.float32 or torch.float64 tensor", t.dtype)
        if key.startswith("net."):
            net_dtype = net_dtype or t.dtype
            if t.dtype != net_dtype:
                raise fail(f"state_dict.{key}", f"{net_dtype}, as the net's other parameters", t.dtype)
        if not bool(torch.isfinite(t).all()):
            raise fail(f"state_dict.{key}", "finite values", _Said("NaN or inf"))


def _unshared(obj: Any) -> Any:
    """A copy of a checkpoint payload in which no two containers or strings are the same object.

    Pickle writes a second reference to an object it has already written as a back-reference, so
    the bytes of ``torch.save`` depend on which equal strings happen to be one object (a config
    key read from YAML, interned by the dataclass, or unpickled from an older checkpoint). Fresh
    copies of every string, list, tuple and dict make the bytes a function of the values alone.
    Tensors are left as they are (the caller clones them).
    """
    if isinstance(obj, dict):
        return {_unshared(k): _unshared(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_unshared(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(_unshared(v) for v in obj)
    if type(obj) is str:
        return obj.encode("utf-8", "surrogatepass").decode("utf-8", "surrogatepass")  # a new object (len > 1)
    return obj


def default_classifier_path() -> Path:
    """Where the shipped paper-mode model lives (``dkpos/recognition/data/default_classifier.pt``)."""
    return Path(str(resources.files("dkpos.recognition") / "data" / DEFAULT_MODEL_NAME))


def load_default_classifier(
    map_location: str | torch.device = "cpu", segment: SegmentConfig | None = None
) -> Classifier:
    """The shipped, trained 7-20-3-3 classifier with its scaler.

    Loading checks (once per process) that the feature extraction still gives the model the features it
    was trained on, and warns if not (see :func:`_warn_if_stale`). ``segment``: the segmentation that
    will cut its input masks (e.g. a pipeline's ``cfg.vision.segment``), checked in place of the one
    recorded in the checkpoint. Regenerate the model with ``python train/train_classifier.py --ship``.
    """
    path = default_classifier_path()
    if not path.is_file():
        raise FileNotFoundError(
            f"the default classifier {str(path)!r} is missing; "
            "regenerate it with `python train/train_classifier.py --ship`"
        )
    clf = Classifier.load(path, map_location=map_location)
    _warn_if_stale(clf, segment)
    return clf


_STALE_WARNED = False


def _warn_if_stale(clf: Classifier, segment: SegmentConfig | None = None) -> None:
    """Warn (once) when the feature extraction gives the shipped model other features than those it was
    trained on.

    Behavioural: the checkpoint's ``features_fingerprint`` (the features of fixed probe inputs,
    :mod:`dkpos.recognition.fingerprint`) is recomputed with the current code and compared within a small
    tolerance, so an edit that leaves the features unchanged does not warn. A model of the ``"pipeline"``
    source is measured under ``segment``, else under the segmentation its checkpoint records
    (``features_segment``; without one there is nothing to compare). A checkpoint without a fingerprint
    falls back to the digest of the feature code's sources.
    """
    global _STALE_WARNED
    if _STALE_WARNED:
        return
    source = clf.metadata.get("features_source", "mask")
    stored = clf.metadata.get("features_fingerprint")
    try:
        if stored is not None:
            if source == "pipeline" and segment is None:
                if clf.metadata.get("features_segment") is None:
                    return
                segment = from_dict(SegmentConfig, clf.metadata["features_segment"])
            stale = not fingerprint.fingerprint_matches(stored, fingerprint.feature_fingerprint(source, segment))
        elif clf.metadata.get("features_digest"):
            stale = fingerprint.source_digest(source) != clf.metadata["features_digest"]
        else:
            return
    except Exception:  # the feature code cannot run here (e.g. a partial install): nothing to compare
        return
    if stale:
        _STALE_WARNED = True
        warnings.warn(
            "the shipped classifier was trained on shape features other than those the current dkpos.vision "
            "code computes; regenerate it with `python train/train_classifier.py --ship`",
            stacklevel=3,
        )
