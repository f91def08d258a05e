"""dkpos.recognition: the paper's target recognition (section "Neural network recognition").

Min-max scaling of the 7 shape features, the 7-20-3-3 back-propagation network,
MATLAB's traingdx optimizer with its stopping rules, and the trained classifier
(inference API and the shipped default model).
"""

from dkpos.recognition.bpnet import BPNet, nguyen_widrow_, rands_
from dkpos.recognition.classifier import Classifier, default_classifier_path, load_default_classifier
from dkpos.recognition.coding import PAPER_CLASS_VALUES, Decision, OutputCoding
from dkpos.recognition.scaling import MinMaxScaler, NotFittedError
from dkpos.recognition.traingdx import BestTracker, GDXHistory, GDXResult, StopRules, TrainGDX, check_stop, train_gdx

__all__ = [
    "Classifier",
    "default_classifier_path",
    "load_default_classifier",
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
