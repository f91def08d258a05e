"""A trained classifier on a labelled feature table: confusion matrix, per-class recognition, Figure 11's values."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from dkpos._checks import check_shape
from dkpos.recognition.classifier import Classifier
from dkpos.recognition.datamodule import ShapeFeatures

__all__ = ["confusion_matrix", "Evaluation", "evaluate", "format_evaluation"]


def confusion_matrix(actual: Tensor, predicted: Tensor, num_classes: int) -> Tensor:
    """``(K,K)`` int64 counts, row = actual class, column = predicted class.

    Predictions outside ``[0,K)`` (e.g. -1 for invalid samples) are not
    counted in any column.
    """
    check_shape("actual", actual, ("N",), expected="(N,)")
    check_shape("predicted", predicted, (actual.shape[0],), expected=f"({actual.shape[0]},)")
    ok = (predicted >= 0) & (predicted < num_classes) & (actual >= 0) & (actual < num_classes)
    flat = actual[ok].long() * num_classes + predicted[ok].long()
    return torch.bincount(flat, minlength=num_classes * num_classes).reshape(num_classes, num_classes)


@dataclass
class Evaluation:
    """Recognition on a labelled set: ``confusion (K,K)``, per-class correct/total, overall rate,
    how many samples were flagged not recognised, and the per-sample values for Figure 11."""

    confusion: Tensor
    correct: dict[str, tuple[int, int]]
    accuracy: float
    not_recognised: int
    predicted_value: Tensor
    actual_value: Tensor
    label: Tensor
    actual: Tensor

    def to_dict(self) -> dict[str, Any]:
        return {
            "confusion": self.confusion.tolist(),
            "correct": {k: list(v) for k, v in self.correct.items()},
            "accuracy": self.accuracy,
            "not_recognised": self.not_recognised,
        }


@torch.no_grad()
def evaluate(classifier: Classifier, data: ShapeFeatures) -> Evaluation:
    """Classify ``data`` (invalid rows count as wrong) and tabulate the result."""
    K = classifier.coding.num_classes
    valid = data.valid & torch.isfinite(data.features).all(dim=1)
    d = classifier.classify(data.features, valid)
    cm = confusion_matrix(data.labels, d.label, K)
    correct = {}
    for k, name in enumerate(classifier.class_names):
        total = int((data.labels == k).sum())
        correct[name] = (int(cm[k, k]), total)
    n = int(data.labels.numel())
    acc = float(cm.diagonal().sum()) / n if n else math.nan
    safe = torch.where(valid[:, None], data.features, torch.zeros_like(data.features))
    value = classifier.class_value(safe).to(torch.float64)
    value = torch.where(valid, value, torch.full_like(value, math.nan))
    actual_value = classifier.coding.class_values.to(torch.float64)[data.labels]
    return Evaluation(cm, correct, acc, int((~d.recognised).sum()), value, actual_value, d.label, data.labels)


def format_evaluation(ev: Evaluation, class_names: tuple[str, ...], title: str) -> str:
    """The confusion matrix and per-class recognition rates as a text table."""
    w = max(9, *(len(n) for n in class_names)) + 1
    lines = [title, "actual \\ predicted".ljust(w + 10) + "".join(n.rjust(w) for n in class_names)]
    for k, name in enumerate(class_names):
        lines.append(name.ljust(w + 10) + "".join(str(int(v)).rjust(w) for v in ev.confusion[k]))
    for name in class_names:
        c, t = ev.correct[name]
        rate = 100.0 * c / t if t else math.nan
        lines.append(f"  {name}: {c}/{t} recognised correctly ({rate:.1f}%)")
    lines.append(f"  recognition rate: {100 * ev.accuracy:.1f}%   (flagged not recognised: {ev.not_recognised})")
    return "\n".join(lines)
