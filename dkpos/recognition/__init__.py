"""dkpos.recognition: the paper's target recognition (section "Neural network recognition") and the default recognizer.

Min-max scaling of the 7 shape features, the 7-20-3-3 back-propagation network,
MATLAB's traingdx optimizer with its stopping rules, and the trained classifier
(inference API and the shipped paper-mode model). The default recognizer is the
same classifier on the RGB-D features of the target's cluster
(:mod:`~dkpos.recognition.features3d`: primitive fit residuals, 3-D extents,
normals and curvatures, the silhouette's invariant features), shipped as a
second checkpoint (:func:`load_rgbd_classifier`).
"""

from dkpos.recognition.bpnet import BPNet, nguyen_widrow_, rands_
from dkpos.recognition.classifier import Classifier, default_classifier_path, load_default_classifier
from dkpos.recognition.coding import PAPER_CLASS_VALUES, Decision, OutputCoding
from dkpos.recognition.features3d import RGBD_FEATURE_NAMES, organized_normals, rgbd_features
from dkpos.recognition.rgbd import load_rgbd_classifier, rgbd_classifier_path
from dkpos.recognition.scaling import MinMaxScaler, NotFittedError
from dkpos.recognition.traingdx import BestTracker, GDXHistory, GDXResult, StopRules, TrainGDX, check_stop, train_gdx

__all__ = [
    "Classifier",
    "default_classifier_path",
    "load_default_classifier",
    "load_rgbd_classifier",
    "rgbd_classifier_path",
    "RGBD_FEATURE_NAMES",
    "rgbd_features",
    "organized_normals",
    "BPNet",
    "nguyen_widrow_",
    "rands_",
    "PAPER_CLASS_VALUES",
    "Decision",
    "OutputCoding",
    "MinMaxScaler",
    "NotFittedError",
    "BestTracker",
    "GDXHistory",
    "GDXResult",
    "StopRules",
    "TrainGDX",
    "check_stop",
    "train_gdx",
]
