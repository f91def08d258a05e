"""Output codings of the classes and the decision rule for each.

The paper: "The elements of the output vector are {cylinder, square, and
spherical}. The normalized values of the output are 0.1, 0.2 and 1", and its
Figure 11 plots one classification value per sample against 0.1 / 0.2 / 1.
We read that as: with the ``"paper"`` coding the target of class k is the
3-vector whose every element is the class value ``v_k`` (so the net's three
outputs all carry the class value and their mean is the plotted value). With
``"onehot"`` the target of class k is the unit vector ``e_k``.

Both are a code matrix ``C (K, n_out)`` (row k = the target of class k), and
one decision rule serves both: the label is the nearest code in Euclidean
distance (for the paper coding that is the class value nearest the mean
output; for one-hot it is the arg-max output). The score is
``clamp(1 - d_k / h_k, 0, 1)``, ``d_k`` the distance to the chosen code and
``h_k`` half the distance from that code to its nearest other code; a sample
is "recognised" when its score reaches ``min_score``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, NamedTuple

import torch
from torch import Tensor, nn

from dkpos._checks import check_floating, check_shape, check_tensor

__all__ = ["PAPER_CLASS_VALUES", "OutputCoding", "Decision"]

#: The paper's normalised output values of cylinder, square (box) and sphere.
PAPER_CLASS_VALUES: tuple[float, float, float] = (0.1, 0.2, 1.0)


class Decision(NamedTuple):
    """Per-sample decision: ``label (B,)`` int64, ``score (B,)`` in [0,1], ``recognised (B,)`` bool."""

    label: Tensor
    score: Tensor
    recognised: Tensor


class OutputCoding(nn.Module):
    """Targets of integer labels, and the decision rule back from net outputs.

    Args:
        kind: ``"paper"`` (every output carries the class value) or ``"onehot"``.
        num_outputs: the net's output size (3 in the paper).
        class_values: one value per class for the paper coding (also the
            per-sample value plotted in Figure 11 for both codings).
        min_score: the score a sample needs to count as recognised.

    Buffers: ``codes (K, num_outputs)``, ``class_values (K,)``.
    """

    def __init__(
        self,
        kind: Literal["paper", "onehot"] = "paper",
        num_outputs: int = 3,
        class_values: Sequence[float] = PAPER_CLASS_VALUES,
        min_score: float = 0.5,
    ):
        super().__init__()
        values = torch.as_tensor([float(v) for v in class_values], dtype=torch.float64)
        K = values.numel()
        if K < 2:
            raise ValueError(f"class_values: expected at least 2 classes, got {K}")
        if torch.unique(values).numel() != K:
            raise ValueError(f"class_values: expected distinct values, got {tuple(class_values)}")
        if not 0.0 <= float(min_score) <= 1.0:
            raise ValueError(f"min_score: expected a value in [0,1], got {min_score!r}")
        if kind == "paper":
            codes = values[:, None].expand(K, num_outputs).clone()
        elif kind == "onehot":
            if num_outputs != K:
                raise ValueError(f"num_outputs: the one-hot coding needs one output per class ({K}), got {num_outputs}")
            codes = torch.eye(K, dtype=torch.float64)
        else:
            raise ValueError(f"kind: expected 'paper' or 'onehot', got {kind!r}")
        self.kind = kind
        self.num_classes = K
        self.num_outputs = num_outputs
        self.min_score = float(min_score)
        self.register_buffer("codes", codes)
        self.register_buffer("class_values", values)
        dist = torch.cdist(codes, codes)
        dist.fill_diagonal_(float("inf"))
        self.register_buffer("half_gap", dist.amin(dim=1) / 2)

    def extra_repr(self) -> str:
        return f"kind={self.kind!r}, num_classes={self.num_classes}, min_score={self.min_score}"

    def encode(self, labels: Tensor, dtype: torch.dtype = torch.float32) -> Tensor:
        """Targets ``(B, num_outputs)`` of integer ``labels (B,)`` in ``[0, K)``."""
        check_shape("labels", check_tensor("labels", labels), ("B",), expected="(B,)")
        if labels.is_floating_point() or labels.dtype == torch.bool or labels.is_complex():
            raise TypeError(f"labels: expected an integer tensor, got {labels.dtype}")
        if labels.numel() and (int(labels.min()) < 0 or int(labels.max()) >= self.num_classes):
            raise ValueError(f"labels: expected values in [0,{self.num_classes}), got [{labels.min()},{labels.max()}]")
        return self.codes.to(device=labels.device, dtype=dtype)[labels.long()]

    def distances(self, outputs: Tensor) -> Tensor:
        """Euclidean distances ``(B,K)`` from net ``outputs (B,num_outputs)`` to every class code."""
        check_shape("outputs", outputs, ("B", self.num_outputs), expected=f"(B,{self.num_outputs})")
        check_floating("outputs", outputs)
        codes = self.codes.to(device=outputs.device, dtype=outputs.dtype)
        return (outputs[:, None, :] - codes[None]).square().sum(-1).clamp_min(0).sqrt()

    def decide(self, outputs: Tensor, valid: Tensor | None = None) -> Decision:
        """Nearest-code label, score and recognised flag of ``outputs (B,num_outputs)``.

        ``valid (B,)`` bool, optional: rows marked False (e.g. an empty mask)
        come back with label -1, score 0 and ``recognised`` False; their
        outputs may be NaN.
        """
        d = self.distances(outputs)
        if valid is not None:
            check_shape("valid", valid, (outputs.shape[0],), expected=f"({outputs.shape[0]},)")
            if valid.dtype != torch.bool:
                raise TypeError(f"valid: expected a bool tensor, got {valid.dtype}")
            d = torch.where(valid[:, None], d, torch.zeros_like(d))
        finite = torch.isfinite(d).all(dim=1)
        d = torch.where(finite[:, None], d, torch.zeros_like(d))
        dk, label = d.min(dim=1)
        h = self.half_gap.to(device=outputs.device, dtype=outputs.dtype)[label]
        score = (1 - dk / h).clamp(0, 1)
        ok = finite if valid is None else (finite & valid)
        score = torch.where(ok, score, torch.zeros_like(score))
        label = torch.where(ok, label, torch.full_like(label, -1))
        return Decision(label, score, ok & (score >= self.min_score))

    def value(self, outputs: Tensor) -> Tensor:
        """The per-sample classification value ``(B,)`` plotted in Figure 11.

        Paper coding: the mean output. One-hot: the class value of the
        arg-max output.
        """
        check_shape("outputs", outputs, ("B", self.num_outputs), expected=f"(B,{self.num_outputs})")
        if self.kind == "paper":
            return outputs.mean(dim=1)
        return self.class_values.to(device=outputs.device, dtype=outputs.dtype)[outputs.argmax(dim=1)]

    def soft_assign(self, outputs: Tensor, temperature: float = 0.05) -> Tensor:
        """Differentiable class probabilities ``(B,K)``: softmax of ``-d^2 / temperature``."""
        if not temperature > 0:
            raise ValueError(f"temperature: expected > 0, got {temperature!r}")
        codes = self.codes.to(device=outputs.device, dtype=outputs.dtype)
        check_shape("outputs", outputs, ("B", self.num_outputs), expected=f"(B,{self.num_outputs})")
        d2 = (outputs[:, None, :] - codes[None]).square().sum(-1)
        return torch.softmax(-d2 / temperature, dim=1)
