"""The paper's sample set as tensors, its stratified split, and the Lightning data module.

The paper ("Target recognition experiment"): 1000 samples of the 7 shape
features (600 cylinder, 200 square, 200 sphere), 900 for training (540 / 180
/ 180) and 100 for testing (60 / 20 / 20). :func:`stratified_split` draws
that split per class from a seed; :class:`ShapeFeatureDataModule` serves it
full batch (one batch per epoch, as traingdx trains). :func:`simulated_shape_features`
renders the simulator's paper-protocol dataset (``dkpos.sim.ShapeSampleDataset``)
and extracts the features with ``dkpos.vision.shape_features``, caching the
result on disk keyed by the seed and the source of both stages.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import lightning as L
import torch
from torch import Tensor
from torch.utils.data import DataLoader, Dataset

from dkpos._checks import check_finite, check_floating, check_shape, check_tensor

__all__ = [
    "stratified_split",
    "ShapeFeatures",
    "simulated_shape_features",
    "pipeline_view_features",
    "concat_features",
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


#: The modules whose code determines the features: the sample set's renderer and the shape features
#: (``"mask"`` source); the target segmenter too for the ``"segmented"`` source.
FEATURE_ROOTS = {
    "mask": ("dkpos.sim.datasets", "dkpos.vision.shape"),
    "segmented": ("dkpos.vision.modules",),
    # the pipeline's own view: the full renderer (arm included) and the pipeline's target segmentation
    "pipeline": ("dkpos.recognition.views", "dkpos.pipeline.perception", "dkpos.vision.modules"),
}
#: Stages the walk does not enter: imported along the way (the scene module knows the arm) but no part of
#: rendering a lone target or measuring its silhouette.
_NOT_FEATURE_CODE = (
    "dkpos.kinematics",
    "dkpos.tracking",
    "dkpos.pipeline",
    "dkpos.io",
    "dkpos.viz",
    "dkpos.recognition",
)
#: For the pipeline source: perception's point-cloud geometry, imported by ``dkpos.pipeline.perception`` but no
#: part of segmenting the target or measuring its silhouette.
_NOT_PIPELINE_FEATURE_CODE = (
    "dkpos.geometry.cloud",
    "dkpos.geometry.fitting",
    "dkpos.geometry.neighbors",
    "dkpos.geometry.surface",
)


def _imported_dkpos_modules(source_file: Path, package: str) -> set[str]:
    """``dkpos`` modules that a file imports (``from dkpos.x import y`` / ``import dkpos.x`` / relative)."""
    import ast

    out: set[str] = set()
    tree = ast.parse(source_file.read_bytes())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([mod] if mod else []))
            if mod.startswith("dkpos"):
                out.add(mod)
                out.update(f"{mod}.{a.name}" for a in node.names)  # "from dkpos.x import module"
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("dkpos"))
    return out


def feature_source_files(source: str = "mask") -> list[Path]:
    """The source files (transitive ``dkpos`` imports of :data:`FEATURE_ROOTS`) the features depend on."""
    import importlib.util

    if source not in FEATURE_ROOTS:
        raise ValueError(f"source: expected one of {tuple(FEATURE_ROOTS)}, got {source!r}")
    if source == "pipeline":  # the paper-protocol renderer (dkpos.sim.datasets) plays no part
        roots = ["dkpos.vision.shape", *FEATURE_ROOTS["pipeline"]]
    else:
        roots = list(FEATURE_ROOTS["mask"]) + (list(FEATURE_ROOTS[source]) if source != "mask" else [])
    seen: dict[str, Path] = {}
    todo = list(roots)
    while todo:
        name = todo.pop()
        if name in seen or (name.startswith(_NOT_FEATURE_CODE) and name not in roots):
            continue
        if source == "pipeline" and name.startswith(_NOT_PIPELINE_FEATURE_CODE):
            continue
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):
            spec = None
        if spec is None or not spec.origin or not spec.origin.endswith(".py"):
            continue  # a name imported from a module, not a module
        path = Path(spec.origin)
        seen[name] = path
        pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
        todo.extend(_imported_dkpos_modules(path, pkg) - seen.keys())
    return [seen[k] for k in sorted(seen)]


def source_digest(source: str = "mask") -> str:
    """A digest of the code the features depend on (:func:`feature_source_files`): a change invalidates the
    feature cache. (Whether a trained model is stale is decided by behaviour instead, see
    :mod:`dkpos.recognition.fingerprint`; the digest is only its fallback for checkpoints without a fingerprint.)"""
    h = hashlib.sha256()
    for p in feature_source_files(source):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def default_cache_dir() -> Path:
    """``$DKPOS_CACHE`` or ``$XDG_CACHE_HOME/dkpos`` (``~/.cache/dkpos``)."""
    if os.environ.get("DKPOS_CACHE"):
        return Path(os.environ["DKPOS_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "dkpos"


def simulated_shape_features(
    seed: int = 0,
    cache_dir: str | Path | None = None,
    batch_size: int = 50,
    use_cache: bool = True,
    progress: bool = False,
    source: str = "mask",
    segmenter: dict | None = None,
    **dataset_kwargs,
) -> ShapeFeatures:
    """Render ``dkpos.sim.ShapeSampleDataset(seed, **dataset_kwargs)`` and extract the 7 shape features.

    Args:
        seed: the dataset's seed (which objects, sizes, colours, poses, noise).
        cache_dir: where to cache the table (default :func:`default_cache_dir`).
        batch_size: masks per ``shape_features`` call.
        use_cache: read / write the cache.
        progress: show a progress bar while extracting.
        source: ``"mask"``: the rendered target silhouettes (the paper's
            binary segmentation, Figure 3(d)-(f)); ``"segmented"``: masks that
            ``dkpos.vision.TargetSegmenter`` segments from the rendered RGB
            images (colours, texture and sensor noise then matter).
        segmenter: ``TargetSegmenter`` overrides for ``source="segmented"``
            (default ``{"invert": True}``: the targets are darker than the table).
        dataset_kwargs: passed to ``ShapeSampleDataset``.

    Returns:
        :class:`ShapeFeatures` with ``features`` in float64.
    """
    from dkpos.sim import ShapeSampleDataset
    from dkpos.vision import shape_features

    if source not in ("mask", "segmented"):
        raise ValueError(f"source: expected 'mask' or 'segmented', got {source!r}")
    seg_kw = dict(segmenter) if segmenter is not None else {"invert": True}
    ident = (int(seed), sorted(dataset_kwargs.items()), source, sorted(seg_kw.items()) if source != "mask" else None)
    key = hashlib.sha256(repr((ident, source_digest(source))).encode()).hexdigest()[:20]
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = cache / f"shape_features_{key}.pt"
    if use_cache and path.is_file():
        try:
            d = torch.load(path, weights_only=True)
            return ShapeFeatures(**d)
        except Exception:  # a stale / partial cache file: rebuild it
            pass
    ds = ShapeSampleDataset(seed=seed, **dataset_kwargs)
    masks = ds.masks
    n = int(masks.shape[0])
    feats, valids = [], []
    starts = range(0, n, batch_size)
    if progress:
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc="shape features", unit="batch")
    seg = None
    if source == "segmented":
        from dkpos.vision import TargetSegmenter

        seg = TargetSegmenter(**seg_kw)
    for s in starts:
        m = masks[s : s + batch_size] if seg is None else seg(ds.images[s : s + batch_size])
        f, v = shape_features(m)
        feats.append(f.to(torch.float64))
        valids.append(v.to(torch.bool))
    out = ShapeFeatures(
        torch.cat(feats) if feats else torch.zeros(0, 7, dtype=torch.float64),
        ds.labels.to(torch.int64).clone(),
        torch.cat(valids) if valids else torch.zeros(0, dtype=torch.bool),
        ds.kind_ids.to(torch.int64).clone(),
        ds.view_ids.to(torch.int64).clone(),
    )
    if use_cache:
        cache.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        torch.save(out.to_dict(), tmp)
        os.replace(tmp, path)
    return out


def pipeline_view_features(
    n: int = 1000,
    seed: int = 1000,
    cache_dir: str | Path | None = None,
    use_cache: bool = True,
    progress: bool = False,
    style: str = "batch",
    window: int = 160,
    pipeline_config=None,
) -> ShapeFeatures:
    """The 7 shape features of targets segmented the way the positioning pipeline segments them.

    Renders the first frame of ``n`` random scenes (``dkpos.sim.TargetViewDataset``: the full
    Kinect camera cropped around the target, the arm at its start pose, sensor noise), segments
    the target with ``dkpos.pipeline.perception.segment_target`` under the pipeline's settings
    (``pipeline_config.vision.segment`` and ``.target``; default ``PipelineConfig()``) and
    measures the region with ``dkpos.vision.shape_features``: the features
    ``perceive_target`` hands the classifier. A scene where nothing is segmented is invalid.

    Args:
        n: number of scenes.
        seed: the scenes' seed.
        cache_dir, use_cache, progress: as :func:`simulated_shape_features`.
        style: ``"batch"``: the scenes of ``sample_scenes(n, seed)``; ``"evaluate"``: scene ``i``
            is ``sample_scenes(1, seed=scene_seed(seed, i))[0]``, as ``dkpos evaluate`` draws them.
        window: crop side (pixels).
        pipeline_config: a ``dkpos.pipeline.PipelineConfig`` (its segmentation settings).

    Returns:
        :class:`ShapeFeatures` (float64 features; ``kind_id`` is the scene index).
    """
    from dkpos.pipeline.perception import segment_target
    from dkpos.pipeline.positioning import PipelineConfig
    from dkpos.recognition.views import TargetViewDataset
    from dkpos.vision import shape_features

    if style not in ("batch", "evaluate"):
        raise ValueError(f"style: expected 'batch' or 'evaluate', got {style!r}")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n: expected an int >= 1, got {n!r}")
    cfg = pipeline_config if pipeline_config is not None else PipelineConfig()
    ident = ("pipeline", int(n), int(seed), style, int(window), repr(cfg.vision.segment), repr(cfg.target))
    key = hashlib.sha256(repr((ident, source_digest("pipeline"))).encode()).hexdigest()[:20]
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = cache / f"pipeline_features_{key}.pt"
    if use_cache and path.is_file():
        try:
            return ShapeFeatures(**torch.load(path, weights_only=True))
        except Exception:  # a stale / partial cache file: rebuild it
            pass
    scenes = None
    if style == "evaluate":
        from dkpos.pipeline.evaluate import scene_seed
        from dkpos.sim import sample_scenes

        scenes = [sample_scenes(1, seed=scene_seed(seed, i))[0] for i in range(n)]
    ds = TargetViewDataset(n, seed, window=window, scenes=scenes, progress=progress)
    feats, valids = [], []
    for s in range(0, len(ds), 50):
        mask, found, _ = segment_target(ds.images[s : s + 50], cfg.vision.segment, cfg.target)
        f, v = shape_features(mask)
        feats.append(f.to(torch.float64))
        valids.append(v.to(torch.bool) & found)
    out = ShapeFeatures(
        torch.cat(feats),
        ds.labels.clone(),
        torch.cat(valids),
        torch.arange(len(ds), dtype=torch.int64),
        None,
    )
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
