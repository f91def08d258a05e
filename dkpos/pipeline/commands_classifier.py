"""``dkpos train-classifier``: train the shape classifiers (same as ``train/train_classifier.py``).

The command joins the stages: the simulator renders the training data (``data.source``:
``"protocol"``, the paper's 1000-sample set, :func:`simulated_shape_features`; ``"pipeline"``, the
targets as the positioning pipeline segments them, :func:`pipeline_view_features`), cached on disk
under the digest of the code that renders and measures it; ``dkpos.recognition.training`` trains
and evaluates on it; ``dkpos.viz.recognition`` draws Figures 10 and 11 (:func:`write_figures`).
With ``--rgbd`` it trains the default recognizer instead: the RGB-D features
(``dkpos.recognition.features3d``) of the simulator's RGB-D target views
(:func:`rgbd_view_features`), trained by ``dkpos.recognition.rgbd_training``.
The stage modules are imported inside the functions, so that ``--help`` loads no torch.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

__all__ = [
    "add_arguments",
    "main",
    "SHIP_OVERRIDES",
    "DATA_MODULES",
    "simulated_shape_features",
    "pipeline_view_features",
    "rgbd_view_features",
    "rgbd_data",
    "training_features",
    "fresh_scenes",
    "write_figures",
    "train",
    "study",
]

#: What ``--ship`` trains (before any ``--set``): the model the pipeline loads sees the pipeline's own masks
#: (targets segmented from rendered scenes), trained by Levenberg-Marquardt (MATLAB newff's default), which
#: fits them where traingdx's 10,000 epochs do not, with one output per class (the one-hot coding): measured
#: (seeds 0-2) 95.2% held out and 92.1% on the 256 evaluation scenes, against 89.8% and 82.3% (seeds 0-4)
#: with the paper's 0.1/0.2/1.0 coding, whose cylinder and box codes lie close together.
SHIP_OVERRIDES = ("data.source=pipeline", "optim.method=trainlm", "net.coding=onehot")

#: The simulator modules that render each feature source's images: with the feature code
#: (``dkpos.recognition.fingerprint.FEATURE_ROOTS``) they key the feature cache.
DATA_MODULES = {
    "mask": ("dkpos.sim.datasets",),
    "segmented": ("dkpos.sim.datasets",),
    "pipeline": ("dkpos.sim.views",),
    "rgbd": ("dkpos.sim.views",),
}


def _pipeline_segment():
    """The positioning pipeline's target segmentation (``PipelineConfig().vision.segment``)."""
    from dkpos.pipeline.config import PipelineConfig

    return PipelineConfig().vision.segment


def simulated_shape_features(
    seed: int = 0,
    cache_dir: str | Path | None = None,
    batch_size: int = 50,
    use_cache: bool = True,
    progress: bool = False,
    source: str = "mask",
    segmenter: dict | None = None,
    **dataset_kwargs,
):
    """The 7 shape features of ``dkpos.sim.ShapeSampleDataset(seed, **dataset_kwargs)``, cached.

    ``source``: ``"mask"`` (the rendered silhouettes) or ``"segmented"`` (``TargetSegmenter(**segmenter)``
    of the rendered RGB); see :func:`dkpos.sim.datasets.shape_sample_features`. ``cache_dir`` (default
    ``$DKPOS_CACHE`` or ``~/.cache/dkpos``) and ``use_cache``: the on-disk cache, keyed by the arguments
    and the source digest. Returns a :class:`~dkpos.recognition.datamodule.ShapeFeatures` (float64).
    """
    from dkpos.recognition.datamodule import ShapeFeatures, cached_features
    from dkpos.recognition.fingerprint import source_digest
    from dkpos.sim.datasets import shape_sample_features

    if source not in ("mask", "segmented"):
        raise ValueError(f"source: expected 'mask' or 'segmented', got {source!r}")
    seg_kw = dict(segmenter) if segmenter is not None else {"invert": True}
    ident = (int(seed), sorted(dataset_kwargs.items()), source, sorted(seg_kw.items()) if source != "mask" else None)
    key = (ident, source_digest(source, DATA_MODULES[source]))

    def build() -> ShapeFeatures:
        return ShapeFeatures(
            **shape_sample_features(seed, source, seg_kw, batch_size=batch_size, progress=progress, **dataset_kwargs)
        )

    return cached_features("shape_features", key, build, cache_dir, use_cache)


def pipeline_view_features(
    n: int = 1000,
    seed: int = 1000,
    cache_dir: str | Path | None = None,
    use_cache: bool = True,
    progress: bool = False,
    style: str = "batch",
    window: int = 160,
    segment=None,
):
    """The 7 shape features of targets segmented the way the positioning pipeline segments them, cached.

    :func:`dkpos.sim.views.target_view_features` of ``n`` scenes of ``seed`` (``style``: ``"batch"``, or
    ``"evaluate"``, the scenes ``dkpos evaluate`` draws) under ``segment`` (default the pipeline's,
    ``PipelineConfig().vision.segment``): the features ``perceive_target`` hands the classifier.
    ``cache_dir``, ``use_cache``: as :func:`simulated_shape_features`. Returns a
    :class:`~dkpos.recognition.datamodule.ShapeFeatures` (``kind_id``: the scene index).
    """
    from dkpos.recognition.datamodule import ShapeFeatures, cached_features
    from dkpos.recognition.fingerprint import source_digest
    from dkpos.sim.views import target_view_features

    segment = segment if segment is not None else _pipeline_segment()
    ident = ("pipeline", n, seed, style, window, repr(segment))
    key = (ident, source_digest("pipeline", DATA_MODULES["pipeline"]))

    def build() -> ShapeFeatures:
        return ShapeFeatures(**target_view_features(n, seed, segment, style=style, window=window, progress=progress))

    return cached_features("pipeline_features", key, build, cache_dir, use_cache)


def rgbd_view_features(
    n: int,
    seed: int,
    cache_dir: str | Path | None = None,
    use_cache: bool = True,
    progress: bool = False,
    batch_size: int = 32,
):
    """The RGB-D features of ``n`` simulated target views of ``seed``, cached.

    ``dkpos.sim.views.iter_rgbd_views(n, seed)`` renders the views (the default
    :class:`~dkpos.sim.views.RGBDViewConfig`: sizes, proportions, bottles and cartons, colours, textures,
    lights, 0.6-2.5 m, elevations, anywhere in the frame, occluders, the sensor's depth) and
    :func:`dkpos.recognition.features3d.rgbd_features` measures each target's cluster (its ground-truth
    visible pixels with a reading, above the bottom cut) in the measured cloud, with the support plane
    as a plane fit would give it. Returns a :class:`~dkpos.recognition.datamodule.ShapeFeatures` in view
    order (``kind_id``: the view index).
    """
    from dkpos.recognition.datamodule import cached_features, rgbd_feature_table
    from dkpos.recognition.fingerprint import source_digest
    from dkpos.sim.views import RGBDViewConfig, iter_rgbd_views

    ident = ("rgbd", int(n), int(seed), repr(RGBDViewConfig()), int(batch_size))
    key = (ident, source_digest("rgbd", DATA_MODULES["rgbd"]))

    def build():
        return rgbd_feature_table(iter_rgbd_views(n, seed, batch_size=batch_size, progress=progress))

    return cached_features("rgbd_features", key, build, cache_dir, use_cache)


def rgbd_data(cfg, progress: bool | None = None):
    """The training views' and the fresh objects' RGB-D features ``cfg.rgbd`` names (fresh: None without a seed)."""
    r, d = cfg.rgbd, cfg.data
    progress = cfg.progress if progress is None else progress
    data = rgbd_view_features(r.train_views, r.train_seed, d.cache_dir, d.use_cache, progress, r.render_batch)
    fresh = None
    if r.fresh_seed is not None:
        fresh = rgbd_view_features(r.fresh_views, r.fresh_seed, d.cache_dir, d.use_cache, progress, r.render_batch)
    return data, fresh


def _protocol(cfg) -> dict[str, Any]:
    """``ShapeSampleDataset`` arguments for a non-default protocol (fewer kinds or views)."""
    from dataclasses import replace

    from dkpos.sim.datasets import ShapeSampleConfig

    d = cfg.data
    if d.kinds_per_class is None and d.views is None:
        return {}
    kw: dict[str, Any] = {}
    if d.kinds_per_class is not None:
        if len(d.kinds_per_class) != 3:
            raise ValueError(f"data.kinds_per_class: expected 3 counts, got {d.kinds_per_class!r}")
        kw["kinds_per_class"] = tuple(int(c) for c in d.kinds_per_class)
    if d.views is not None:
        kw["views"] = int(d.views)
    return {"config": replace(ShapeSampleConfig(), **kw)}


def training_features(cfg, progress: bool | None = None):
    """The feature table ``cfg.data.source`` names: the paper-protocol set of ``data.seed``, or the
    pipeline views of every seed of ``data.pipeline_seeds`` (``data.pipeline_scenes`` each), stacked."""
    from dkpos.recognition.datamodule import concat_features
    from dkpos.recognition.training import check_source

    d = cfg.data
    progress = cfg.progress if progress is None else progress
    if check_source(cfg) == "pipeline":
        return concat_features(
            [
                pipeline_view_features(d.pipeline_scenes, s, d.cache_dir, use_cache=d.use_cache, progress=progress)
                for s in d.pipeline_seeds
            ]
        )
    return simulated_shape_features(d.seed, d.cache_dir, use_cache=d.use_cache, progress=progress, **_protocol(cfg))


def fresh_scenes(cfg, progress: bool | None = None, segmented: bool = True):
    """The scenes a trained model is checked on (a :class:`~dkpos.recognition.training.FreshScenes`, or None).

    The ``"pipeline"`` source: the ``data.pipeline_eval_scenes`` scenes of ``dkpos evaluate`` seed
    ``data.pipeline_eval_seed`` (None: no check). The ``"protocol"`` source: the protocol set of
    ``data.robustness_seed`` (None: no check) and, with ``segmented`` and ``data.robustness_segmented``,
    its masks segmented from the RGB images.
    """
    from dkpos.recognition.training import FreshScenes, check_source

    d = cfg.data
    progress = cfg.progress if progress is None else progress
    if check_source(cfg) == "pipeline":
        if d.pipeline_eval_seed is None:
            return None
        seed, n = d.pipeline_eval_seed, d.pipeline_eval_scenes
        data = pipeline_view_features(n, seed, d.cache_dir, use_cache=d.use_cache, progress=progress, style="evaluate")
        title = (
            f"Held-out pipeline views: the {n} scenes of `dkpos evaluate` seed {seed}, "
            "masks from the pipeline's segmentation:"
        )
        return FreshScenes(data, seed, title)
    if d.robustness_seed is None:
        return None
    seed, kw = d.robustness_seed, _protocol(cfg)
    data = simulated_shape_features(seed, d.cache_dir, use_cache=d.use_cache, progress=progress, **kw)
    seg = None
    if segmented and d.robustness_segmented:
        seg = simulated_shape_features(
            seed, d.cache_dir, use_cache=d.use_cache, progress=progress, source="segmented", **kw
        )
    return FreshScenes(data, seed, f"Robustness: fresh scenes (seed {seed}):", seg)


def write_figures(run, dm, ev_test, cfg, out: Path) -> dict[str, str]:
    """Figures 10 (MSE per epoch) and 11 (test predictions, grouped by class as the paper's) into ``out``:
    the ``plot`` of :func:`dkpos.recognition.training.run_training`."""
    import torch

    from dkpos.viz.recognition import plot_test_predictions, plot_training_mse

    h = run.history
    best = run.best_epoch if run.best_epoch >= 0 else run.epochs
    fig10, fig11 = out / "fig10_mse.png", out / "fig11_test_predictions.png"
    plot_training_mse(h.perf, h.tperf, cfg.optim.goal, h.vperf if dm.val.labels.numel() else None, best, fig10)
    order = torch.argsort(dm.test.labels, stable=True)
    plot_test_predictions(
        ev_test.predicted_value[order],
        ev_test.actual_value[order],
        run.classifier.coding.class_values.tolist(),
        run.classifier.class_names,
        fig11,
    )
    return {"fig10": str(fig10), "fig11": str(fig11)}


def train(cfg, ship: bool = False, echo: Any = print) -> dict[str, Any]:
    """One training run on the data ``cfg`` names: features rendered (or read from the cache) before
    training, the fresh scenes after it, figures by :func:`write_figures`; returns the report."""
    from dkpos.recognition.training import run_training

    segment = _pipeline_segment() if cfg.data.source == "pipeline" else None
    return run_training(
        cfg,
        lambda: training_features(cfg),
        lambda: fresh_scenes(cfg),
        segment=segment,
        ship=ship,
        echo=echo,
        plot=write_figures,
    )


def study(cfg, seeds: list[int], echo: Any = print) -> dict[str, Any]:
    """A seed study (:func:`dkpos.recognition.study.seed_study`) on the data ``cfg`` names, the fresh
    scenes' silhouettes or pipeline views included."""
    from dkpos.recognition.study import seed_study
    from dkpos.recognition.training import check_source

    if not seeds:
        raise ValueError("seeds: expected at least one seed")
    check_source(cfg)
    data = training_features(cfg, progress=False)
    fresh = fresh_scenes(cfg, progress=False, segmented=False)
    return seed_study(cfg, seeds, data, fresh.data if fresh is not None else None, echo=echo)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", type=Path, default=None, help="YAML config (default: configs/classifier.yaml, else built-in)"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one config key, e.g. --set optim.epochs=2000 (repeatable)",
    )
    parser.add_argument("--out", type=Path, default=None, help="output folder (config key out_dir)")
    parser.add_argument("--print-config", action="store_true", help="print the resolved settings (YAML) and exit")
    parser.add_argument("--seed", type=int, default=None, help="initial-weight seed (config key seed)")
    parser.add_argument("--engine", choices=["lightning", "plain"], default=None, help="training loop")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--no-figures", action="store_true", help="do not write Figures 10 and 11")
    parser.add_argument(
        "--seeds",
        default=None,
        metavar="LIST",
        help="seed study instead of one run: train from each initial-weight seed (e.g. 0-4 or 0,3,7) on the same "
        "data and split, print per-seed epochs, MSE, time and recognition rates with their mean (seed_study.json)",
    )
    parser.add_argument(
        "--ship",
        action="store_true",
        help="train the shipped model (on the pipeline's own target masks, trainlm, one-hot coding; --set still "
        "overrides) "
        "and write it as the package default (dkpos/recognition/data); with --rgbd, the RGB-D recognizer "
        "(rgbd_classifier.pt)",
    )
    parser.add_argument(
        "--rgbd",
        action="store_true",
        help="train the default recognizer instead: a net on the RGB-D features of simulated target views "
        "(config section rgbd); with --seeds, its seed study",
    )


def _rgbd_main(cfg, seeds: list[int] | None, ship: bool, echo: Any) -> float:
    """``--rgbd``: one training run (shipped with ``ship``) or a seed study; returns the held-out accuracy."""
    from dkpos.recognition.training import rgbd_seed_study, run_rgbd_training

    data, fresh = rgbd_data(cfg)
    if seeds is not None:
        return rgbd_seed_study(cfg, seeds, data, fresh, echo=echo)["summary"]["test_mean"]
    return run_rgbd_training(cfg, data, fresh, ship=ship, echo=echo)["test"]["accuracy"]


def _overrides(args: argparse.Namespace) -> list[str]:
    """The config overrides the flags stand for, after ``--ship``'s and the ``--set`` ones."""
    ship_paper = args.ship and not getattr(args, "rgbd", False)
    overrides = (list(SHIP_OVERRIDES) if ship_paper else []) + list(args.overrides)
    if args.out is not None:
        overrides.append(f"out_dir={args.out}")
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    if args.engine is not None:
        overrides.append(f"engine={args.engine}")
    if args.no_progress:
        overrides.append("progress=false")
    if args.no_figures:
        overrides.append("figures=false")
    return overrides


def main(args: argparse.Namespace) -> int:
    from dkpos.config import ConfigError, config_header, default_config_path, dump_config, load_config
    from dkpos.outputs import OutputError, output_folder
    from dkpos.recognition.config import ClassifierTrainConfig
    from dkpos.recognition.study import parse_seeds

    path = args.config if args.config is not None else default_config_path("classifier.yaml")
    try:
        cfg = load_config(ClassifierTrainConfig, path, _overrides(args))
    except ConfigError as e:
        print(f"dkpos train-classifier: {e}", file=sys.stderr)
        return 2
    text = dump_config(cfg, config_header("dkpos train-classifier"))
    if args.print_config:
        print(text, end="")
        return 0
    seeds = None
    if getattr(args, "seeds", None) is not None:
        if args.ship:
            print(
                "dkpos train-classifier: --seeds and --ship do not go together (a study ships nothing)", file=sys.stderr
            )
            return 2
        try:
            seeds = parse_seeds(args.seeds)
        except ValueError as e:
            print(f"dkpos train-classifier: {e}", file=sys.stderr)
            return 2
    dest = Path(cfg.out_dir)
    try:
        with output_folder(dest, option="--out") as tmp:
            (tmp / "config.yaml").write_text(text)

            # Paths printed during the run name the destination, where the files are once it ends.
            def echo(text):
                print(str(text).replace(str(tmp), str(dest)))

            cfg.out_dir = str(tmp)
            if getattr(args, "rgbd", False):
                accuracy = _rgbd_main(cfg, seeds, args.ship, echo)
            elif seeds is not None:
                accuracy = study(cfg, seeds, echo=echo)["summary"]["test_mean"]
            else:
                accuracy = train(cfg, ship=args.ship, echo=echo)["test"]["accuracy"]
    except OutputError as e:
        print(f"dkpos train-classifier: {e}", file=sys.stderr)
        return 2
    return 0 if accuracy == accuracy else 1
