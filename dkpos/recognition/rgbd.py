"""The default recognizer: a BP net on the RGB-D features of the target cluster, its checkpoint and loader.

The shipped model (``dkpos/recognition/data/rgbd_classifier.pt``) is a :class:`~dkpos.recognition.Classifier`
whose ``feature_set`` is ``"rgbd"``: its net reads :data:`~dkpos.recognition.features3d.RGBD_FEATURE_NAMES`,
which :meth:`~dkpos.recognition.Classifier.classify_target` computes from the cluster's mask, its organized
cloud and the support plane::

    clf = load_rgbd_classifier()
    decision = clf.classify_target(mask, cloud, up_cam, support)    # (B,1,H,W), (B,H,W,3), (B,3), (B,)

Train and ship it with ``python train/train_classifier.py --rgbd --ship`` (:mod:`dkpos.recognition.rgbd_training`).
"""

from __future__ import annotations

import warnings
from importlib import resources
from pathlib import Path

import torch

from dkpos.errors import CheckpointError
from dkpos.recognition import fingerprint
from dkpos.recognition.classifier import Classifier

__all__ = ["RGBD_MODEL_NAME", "rgbd_classifier_path", "load_rgbd_classifier"]

RGBD_MODEL_NAME = "rgbd_classifier.pt"
_STALE_WARNED = False


def rgbd_classifier_path() -> Path:
    """Where the shipped RGB-D recognizer lives (``dkpos/recognition/data/rgbd_classifier.pt``)."""
    return Path(str(resources.files("dkpos.recognition") / "data" / RGBD_MODEL_NAME))


def load_rgbd_classifier(map_location: str | torch.device = "cpu") -> Classifier:
    """The shipped default recognizer (feature set ``"rgbd"``), trained, with its scaler.

    Loading checks (once per process) that :mod:`~dkpos.recognition.features3d` still gives the features of
    the fingerprint probes (:func:`~dkpos.recognition.fingerprint.probe_clouds`) the model recorded, and
    warns if not.

    Raises:
        FileNotFoundError: the checkpoint is missing.
        CheckpointError: it is not a trained RGB-D classifier (see :meth:`Classifier.load`).
    """
    path = rgbd_classifier_path()
    if not path.is_file():
        raise FileNotFoundError(
            f"the RGB-D classifier {str(path)!r} is missing; regenerate it with "
            "`python train/train_classifier.py --rgbd --ship`"
        )
    clf = Classifier.load(path, map_location=map_location)
    if clf.feature_set != "rgbd":
        raise CheckpointError(f"checkpoint {str(path)!r} holds a {clf.feature_set!r} classifier, not an RGB-D one")
    _warn_if_stale(clf)
    return clf


def _warn_if_stale(clf: Classifier) -> None:
    """Warn (once) when the feature code gives the model other features of the probes than it recorded."""
    global _STALE_WARNED
    stored = clf.metadata.get("features_fingerprint")
    if _STALE_WARNED or stored is None:
        return
    try:
        stale = not fingerprint.fingerprint_matches(stored, fingerprint.feature_fingerprint("rgbd"))
    except Exception:  # the feature code cannot run here (e.g. a partial install): nothing to compare
        return
    if stale:
        _STALE_WARNED = True
        warnings.warn(
            "the shipped RGB-D classifier was trained on features other than those the current "
            "dkpos.recognition.features3d code computes; regenerate it with "
            "`python train/train_classifier.py --rgbd --ship`",
            stacklevel=3,
        )
