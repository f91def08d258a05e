"""The trained shape classifier: scaler + BP net + output coding, its checkpoint, and the shipped default.

Inference API (what the pipeline uses)::

    clf = load_default_classifier()          # the shipped model and its scaler
    out = clf.classify(features)             # features (B,7) -> Decision(label, score, recognised)
    out = clf.classify_masks(masks)          # masks (B,1,H,W) -> the same, features by dkpos.vision
    outputs = clf(features)                  # (B,3) raw net outputs, differentiable

``label`` indexes :data:`dkpos.types.TARGET_CLASSES` (cylinder, box,
sphere); a sample that is not recognised (score under ``min_score``, or an
invalid mask) comes back with ``recognised`` False (and label -1 where the
features are invalid), never as an exception.
"""

from __future__ import annotations

import io
import warnings
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import torch
from torch import Tensor, nn

from dkpos._checks import check_finite, check_floating, check_shape, check_tensor
from dkpos.recognition.bpnet import BPNet
from dkpos.recognition.coding import PAPER_CLASS_VALUES, Decision, OutputCoding
from dkpos.recognition.scaling import MinMaxScaler, NotFittedError
from dkpos.types import TARGET_CLASSES

__all__ = ["Classifier", "load_default_classifier", "default_classifier_path", "CHECKPOINT_FORMAT"]

CHECKPOINT_FORMAT = "dkpos.recognition.Classifier"
CHECKPOINT_VERSION = 1
DEFAULT_MODEL_NAME = "default_classifier.pt"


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
    ):
        super().__init__()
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
        return f"classes={self.class_names}, trained={self.is_trained}"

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

        An empty or degenerate mask (no valid features) comes back not recognised.
        """
        from dkpos.vision import shape_features

        check_shape("masks", check_tensor("masks", masks), ("B", 1, "H", "W"), expected="(B,1,H,W)")
        self._require_trained()
        features, valid = shape_features(masks)
        dtype = features.dtype if features.is_floating_point() else torch.float32
        return self.classify(features.to(dtype), valid.to(torch.bool))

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

        Raises:
            FileNotFoundError: ``path`` does not exist.
            ValueError: not a dkpos classifier checkpoint, or a newer format.
            NotFittedError: the checkpoint holds an untrained classifier
                (unless ``require_trained=False``).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(
                f"checkpoint: {str(path)!r} does not exist (train one with `dkpos train-classifier`)"
            )
        try:
            payload = torch.load(path, map_location=map_location, weights_only=True)
        except Exception as e:  # pickle / zip errors of a file that is not a torch checkpoint
            raise ValueError(f"checkpoint: {str(path)!r} is not a readable torch checkpoint ({e})") from e
        if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"checkpoint: {str(path)!r} is not a {CHECKPOINT_FORMAT} checkpoint")
        if int(payload.get("version", 0)) > CHECKPOINT_VERSION:
            raise ValueError(
                f"checkpoint: {str(path)!r} has format version {payload['version']}, "
                f"this dkpos reads up to {CHECKPOINT_VERSION}"
            )
        return cls.from_payload(payload, require_trained=require_trained, source=str(path))

    @classmethod
    def from_payload(
        cls, payload: Mapping[str, Any], require_trained: bool = True, source: str = "payload"
    ) -> Classifier:
        """Build from the dict :meth:`save` writes (``spec``, ``state_dict``, ``metadata``)."""
        spec = dict(payload["spec"])
        state = payload["state_dict"]
        dtype = state["net.layers.0.weight"].dtype
        clf = cls(**spec, dtype=dtype)
        clf.load_state_dict(state)
        clf.metadata = dict(payload.get("metadata", {}))
        if require_trained and not clf.is_trained:
            raise NotFittedError(f"checkpoint: {source} holds an untrained classifier")
        return clf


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
    """Where the shipped default model lives (``dkpos/recognition/data/default_classifier.pt``)."""
    return Path(str(resources.files("dkpos.recognition") / "data" / DEFAULT_MODEL_NAME))


def load_default_classifier(map_location: str | torch.device = "cpu") -> Classifier:
    """The shipped, trained 7-20-3-3 classifier with its scaler.

    Regenerate it with ``python train/train_classifier.py --ship``.
    """
    path = default_classifier_path()
    if not path.is_file():
        raise FileNotFoundError(
            f"the default classifier {str(path)!r} is missing; "
            "regenerate it with `python train/train_classifier.py --ship`"
        )
    clf = Classifier.load(path, map_location=map_location)
    _warn_if_stale(clf)
    return clf


_STALE_WARNED = False


def _warn_if_stale(clf: Classifier) -> None:
    """Warn (once) when the feature extraction would no longer give the shipped model the features it was
    trained on.

    Behavioural: the checkpoint's ``features_fingerprint`` (the features of fixed probe inputs,
    :mod:`dkpos.recognition.fingerprint`) is recomputed with the current code and compared within a small
    tolerance, so an edit that leaves the features unchanged does not warn. A checkpoint without one
    (written before the fingerprint existed) falls back to the digest of the feature code's sources.
    """
    global _STALE_WARNED
    if _STALE_WARNED:
        return
    source = clf.metadata.get("features_source", "mask")
    stored = clf.metadata.get("features_fingerprint")
    try:
        if stored is not None:
            from dkpos.recognition.fingerprint import feature_fingerprint, fingerprint_matches

            stale = not fingerprint_matches(stored, feature_fingerprint(source))
        elif clf.metadata.get("features_digest"):
            from dkpos.recognition.datamodule import source_digest

            stale = source_digest(source) != clf.metadata["features_digest"]
        else:
            return
    except Exception:  # the feature code cannot run here (e.g. a partial install): nothing to compare
        return
    if stale:
        _STALE_WARNED = True
        warnings.warn(
            "the shipped classifier was trained on shape features that the current dkpos.vision / "
            "dkpos.pipeline code no longer computes; regenerate it with `python train/train_classifier.py --ship`",
            stacklevel=3,
        )
