"""The classifier's training data: a feature table, its stratified split, and the Lightning data module.

The paper ("Target recognition experiment"): 1000 samples of the 7 shape
features (600 cylinder, 200 square, 200 sphere), 900 for training (540 / 180
/ 180) and 100 for testing (60 / 20 / 20). :func:`stratified_split` draws
that split per class from a seed; :class:`ShapeFeatureDataModule` serves it
full batch (one batch per epoch, as traingdx trains). The tables come from
the caller (``dkpos train-classifier`` renders them with the simulator);
:func:`cached_features` keeps one on disk under a key the caller derives from
what made it (seeds, settings, the digest of the code).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import lightning as L
import torch
from torch import Tensor
from torch.utils.data import DataLoader, Dataset

from dkpos._checks import check_finite, check_floating, check_shape, check_tensor
from dkpos.recognition.features3d import rgbd_features

__all__ = [
    "stratified_split",
    "ShapeFeatures",
    "default_cache_dir",
    "cached_features",
    "concat_features",
    "rgbd_feature_table",
    "ShapeFeatureDataModule",
    "FullBatch",
]


def stratified_split(
    labels: Tensor,
    test_fraction: float = 0.1,
    val_fraction: float = 0.0,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """Per-class random split of sample indices into train / validation / test.

    Each class c with n_c samples gives ``round(n_c * test_fraction)`` test and
    ``round(n_c * val_fraction)`` validation samples, drawn without replacement
    from ``generator``; the rest train. The paper's 600/200/200 with 0.1
    gives 60/20/20 test samples.

    Args:
        labels: ``(N,)`` integer class labels (>= 0).

    Returns:
        ``(train, val, test)`` int64 index tensors, each sorted.
    """
    check_shape("labels", check_tensor("labels", labels), ("N",), expected="(N,)")
    if labels.is_floating_point() or labels.dtype == torch.bool:
        raise TypeError(f"labels: expected an integer tensor, got {labels.dtype}")
    if not (0 <= test_fraction < 1 and 0 <= val_fraction < 1 and test_fraction + val_fraction < 1):
        raise ValueError(
            f"test_fraction, val_fraction: expected fractions in [0,1) summing below 1, "
            f"got {test_fraction!r} and {val_fraction!r}"
        )
    if labels.numel() and int(labels.min()) < 0:
        raise ValueError("labels: expected non-negative class labels")
    labels = labels.cpu()
    train, val, test = [], [], []
    for c in torch.unique(labels).tolist():  # a loop over the (3) classes, not the samples
        idx = (labels == c).nonzero().flatten()
        idx = idx[torch.randperm(idx.numel(), generator=generator)]
        n_test = int(round(idx.numel() * test_fraction))
        n_val = int(round(idx.numel() * val_fraction))
        test.append(idx[:n_test])
        val.append(idx[n_test : n_test + n_val])
        train.append(idx[n_test + n_val :])

    def cat(parts: list[Tensor]) -> Tensor:
        return torch.cat(parts).sort().values if parts else torch.zeros(0, dtype=torch.int64)

    return cat(train), cat(val), cat(test)


@dataclass
class ShapeFeatures:
    """A feature table: ``features (N,F)`` float64, ``labels (N,)`` int64, ``valid (N,)`` bool and,
    where known, ``kind_id (N,)`` / ``view_id (N,)`` (which object and which viewing angle)."""

    features: Tensor
    labels: Tensor
    valid: Tensor
    kind_id: Tensor | None = None
    view_id: Tensor | None = None

    def subset(self, mask_or_index: Tensor) -> ShapeFeatures:
        """The rows selected by a bool mask or an index tensor."""

        def pick(t: Tensor | None) -> Tensor | None:
            return None if t is None else t[mask_or_index]

        return ShapeFeatures(
            self.features[mask_or_index],
            self.labels[mask_or_index],
            self.valid[mask_or_index],
            pick(self.kind_id),
            pick(self.view_id),
        )

    def only_valid(self) -> ShapeFeatures:
        """The rows whose features are valid (finite; the mask had a contour)."""
        return self.subset(self.valid)

    def to_dict(self) -> dict[str, Tensor]:
        d = {"features": self.features, "labels": self.labels, "valid": self.valid}
        if self.kind_id is not None:
            d["kind_id"] = self.kind_id
        if self.view_id is not None:
            d["view_id"] = self.view_id
        return d


def default_cache_dir() -> Path:
    """``$DKPOS_CACHE`` or ``$XDG_CACHE_HOME/dkpos`` (``~/.cache/dkpos``)."""
    if os.environ.get("DKPOS_CACHE"):
        return Path(os.environ["DKPOS_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "dkpos"


def cached_features(
    name: str,
    key: object,
    build: Callable[[], ShapeFeatures],
    cache_dir: str | Path | None = None,
    use_cache: bool = True,
) -> ShapeFeatures:
    """The feature table cached as ``<cache_dir>/<name>_<hash of key>.pt``, built by ``build()`` when absent.

    Args:
        name: the file-name prefix (which kind of table).
        key: everything the table depends on (its ``repr`` is hashed): seeds, settings and the digest
            of the code that renders and measures it, so that a change of any gives a new file.
        build: makes the table.
        cache_dir: default :func:`default_cache_dir`.
        use_cache: read and write the cache (False: always build, write nothing).
    """
    digest = hashlib.sha256(repr(key).encode()).hexdigest()[:20]
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = cache / f"{name}_{digest}.pt"
    if use_cache and path.is_file():
        try:
            return ShapeFeatures(**torch.load(path, weights_only=True))
        except Exception:  # a stale / partial cache file: rebuild it
            pass
    out = build()
    if use_cache:
        cache.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        torch.save(out.to_dict(), tmp)
        os.replace(tmp, path)
    return out


def concat_features(parts: list[ShapeFeatures]) -> ShapeFeatures:
    """Stack feature tables (``kind_id`` offset so that ids stay distinct; ``view_id`` kept where all have one)."""
    if not parts:
        raise ValueError("parts: expected at least one feature table")
    kind, off = [], 0
    for p in parts:
        k = p.kind_id if p.kind_id is not None else torch.arange(p.labels.numel())
        kind.append(k + off)
        off += int(k.max()) + 1 if k.numel() else 0
    views = None if any(p.view_id is None for p in parts) else torch.cat([p.view_id for p in parts])
    return ShapeFeatures(
        torch.cat([p.features for p in parts]),
        torch.cat([p.labels for p in parts]),
        torch.cat([p.valid for p in parts]),
        torch.cat(kind),
        views,
    )


def rgbd_feature_table(batches: Iterable[dict]) -> ShapeFeatures:
    """The RGB-D features (:func:`~dkpos.recognition.features3d.rgbd_features`) of rendered target views.

    Args:
        batches: dicts with ``cloud (B,H,W,3)`` (m), ``mask (B,1,H,W)`` bool (the target's cluster), ``up
            (B,3)``, ``support (B,)``, ``label (B,)`` and ``index (B,)`` (which view), e.g. the batches of
            ``dkpos.sim.views.iter_rgbd_views``.

    Returns:
        the table in view order (float64 features; ``kind_id`` the view index).
    """
    feats, labels, valid, index = [], [], [], []
    for o in batches:
        f, v = rgbd_features(o["cloud"].to(torch.float64), o["mask"], o["up"], o["support"])
        feats.append(f)
        valid.append(v)
        labels.append(o["label"].to(torch.int64))
        index.append(o["index"].to(torch.int64))
    if not feats:
        raise ValueError("batches: expected at least one batch of views")
    order = torch.argsort(torch.cat(index))
    return ShapeFeatures(
        torch.cat(feats)[order], torch.cat(labels)[order], torch.cat(valid)[order], torch.cat(index)[order]
    )


class FullBatch(Dataset):
    """A dataset whose every one of ``repeats`` items is the whole ``(features, labels)`` set.

    Full-batch training: each item is one traingdx epoch; ``repeats > 1``
    packs several of them into one Lightning epoch, which saves Lightning's
    per-epoch overhead (the traingdx epochs are counted by the module).
    """

    def __init__(self, features: Tensor, labels: Tensor, repeats: int = 1):
        self.features, self.labels = features, labels
        self.repeats = int(repeats)

    def __len__(self) -> int:
        return self.repeats

    def __getitem__(self, i: int) -> tuple[Tensor, Tensor]:
        if not 0 <= i < self.repeats:
            raise IndexError(i)
        return self.features, self.labels


class ShapeFeatureDataModule(L.LightningDataModule):
    """Full-batch train / validation / test loaders over a feature table, split per class.

    Args:
        data: the feature table; invalid rows are dropped.
        test_fraction: the paper's 100 of 1000 (0.1).
        val_fraction: the paper has no validation set (0.0); with one,
            traingdx's ``max_fail`` rule applies.
        seed: the split's seed.
        steps_per_epoch: traingdx epochs (training batches) per Lightning epoch.

    After ``setup()``: ``train``, ``val``, ``test`` (:class:`ShapeFeatures`,
    ``val`` possibly empty) and ``num_dropped`` (invalid rows).
    """

    def __init__(
        self,
        data: ShapeFeatures,
        test_fraction: float = 0.1,
        val_fraction: float = 0.0,
        seed: int = 0,
        steps_per_epoch: int = 1,
    ):
        super().__init__()
        if isinstance(steps_per_epoch, bool) or not isinstance(steps_per_epoch, int) or steps_per_epoch < 1:
            raise ValueError(f"steps_per_epoch: expected an int >= 1, got {steps_per_epoch!r}")
        self.steps_per_epoch = steps_per_epoch
        check_shape("data.features", data.features, ("N", None), expected="(N,F)")
        check_shape("data.labels", data.labels, (data.features.shape[0],), expected=f"({data.features.shape[0]},)")
        check_floating("data.features", data.features)
        self.data = data
        self.test_fraction = float(test_fraction)
        self.val_fraction = float(val_fraction)
        self.seed = int(seed)
        self.train = self.val = self.test = None
        self.num_dropped = 0

    def setup(self, stage: str | None = None) -> None:
        if self.train is not None:
            return
        valid = self.data.valid & torch.isfinite(self.data.features).all(dim=1)
        self.num_dropped = int((~valid).sum())
        data = self.data.subset(valid)
        check_finite("data.features", data.features)
        g = torch.Generator().manual_seed(self.seed)
        tr, va, te = stratified_split(data.labels, self.test_fraction, self.val_fraction, g)
        self.train, self.val, self.test = data.subset(tr), data.subset(va), data.subset(te)
        if self.train.labels.numel() == 0:
            raise ValueError("data: no valid training samples")

    def _loader(self, part: ShapeFeatures | None, repeats: int = 1) -> DataLoader:
        if part is None:
            raise RuntimeError("ShapeFeatureDataModule: call setup() first")
        ds = FullBatch(part.features, part.labels, repeats)
        return DataLoader(ds, batch_size=None, shuffle=False, num_workers=0)

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train, self.steps_per_epoch)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val)

    def test_dataloader(self) -> DataLoader:
        return self._loader(self.test)
