"""Integration with the simulator's paper-protocol dataset and the vision stage's shape features."""

import json

import pytest
import torch

import dkpos.sim.datasets
from dkpos.cli import main as cli_main
from dkpos.pipeline.commands_classifier import simulated_shape_features
from dkpos.recognition import Classifier, load_default_classifier
from dkpos.sim import ShapeSampleConfig, ShapeSampleDataset
from dkpos.vision import shape_features

TINY = ShapeSampleConfig(kinds_per_class=(4, 2, 2), views=5)  # 40 samples


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A feature cache holding the tiny protocol's seed 0: rendered once for the module."""
    d = tmp_path_factory.mktemp("features")
    simulated_shape_features(0, d, config=TINY, batch_size=7)
    return d


def test_features_are_the_vision_stage_features_of_the_dataset_masks(cache):
    data = simulated_shape_features(0, cache, config=TINY)
    ds = ShapeSampleDataset(0, config=TINY)
    f, v = shape_features(ds.masks)
    # exact, though batched by 7 there and all at once here: the features are integer pixel counts and per-mask
    # elementwise functions, maxima and minima of them, with no floating-point sum across pixels or masks that a
    # batch size or thread count could reorder
    torch.testing.assert_close(data.features, f.to(torch.float64), rtol=0, atol=0)
    assert torch.equal(data.valid, v) and torch.equal(data.labels, ds.labels)
    assert torch.equal(data.kind_id, ds.kind_ids) and torch.equal(data.view_id, ds.view_ids)
    assert data.labels.tolist() == [0] * 20 + [1] * 10 + [2] * 10


def test_segmented_source_runs_the_vision_segmenter_on_the_rgb(cache):
    from dkpos.vision import TargetSegmenter

    data = simulated_shape_features(0, cache, config=TINY, source="segmented", batch_size=16)
    ds = ShapeSampleDataset(0, config=TINY)
    f, v = shape_features(TargetSegmenter(invert=True)(ds.images))
    torch.testing.assert_close(data.features, f.to(torch.float64), rtol=0, atol=0)
    assert torch.equal(data.valid, v)
    with pytest.raises(ValueError, match="source"):
        simulated_shape_features(0, cache, config=TINY, source="depth")


def test_feature_cache_is_reused(cache, monkeypatch):
    assert len(list(cache.glob("shape_features_*.pt"))) >= 1

    def no_render(*args, **kwargs):
        raise AssertionError("rendered again despite the cache")

    monkeypatch.setattr(dkpos.sim.datasets, "ShapeSampleDataset", no_render)
    b = simulated_shape_features(0, cache, config=TINY)
    assert b.labels.numel() == 40 and b.valid.all()
    with pytest.raises(AssertionError, match="rendered again"):
        simulated_shape_features(5, cache, config=TINY)  # another seed is another set
    with pytest.raises(AssertionError, match="rendered again"):
        simulated_shape_features(0, cache, config=TINY, use_cache=False)


def test_cli_train_classifier_runs_end_to_end(tmp_path, cache, capsys):
    out = tmp_path / "run"
    rc = cli_main(
        [
            "train-classifier",
            "--out",
            str(out),
            "--no-progress",
            "--set",
            "data.kinds_per_class=[4,2,2]",
            "--set",
            "data.views=5",
            "--set",
            f"data.cache_dir={cache}",
            "--set",
            "optim.epochs=30",
            "--set",
            "data.test_fraction=0.2",
            "--set",
            "data.robustness_seed=0",  # the cached set: this test checks the plumbing, not the robustness
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "Held-out test set (8 samples)" in text and "Robustness: fresh scenes (seed 0)" in text
    report = json.loads((out / "report.json").read_text())
    assert report["num_train"] == 32 and report["num_test"] == 8
    assert report["robustness"]["seed"] == 0 and sum(t for _, t in report["robustness"]["correct"].values()) == 40
    assert (out / "fig10_mse.png").is_file() and (out / "fig11_test_predictions.png").is_file()
    assert (out / "classifier.pt").is_file()
    assert sum(t for _, t in report["robustness_segmented"]["correct"].values()) == 40
    assert "masks segmented from RGB" in text


def test_bad_cli_config_key_is_reported(tmp_path, capsys):
    assert cli_main(["train-classifier", "--set", "optim.epoch=3", "--out", str(tmp_path)]) == 2
    assert "optim.epoch" in capsys.readouterr().err


def test_default_classifier_classifies_masks(cache):
    clf = load_default_classifier()
    ds = ShapeSampleDataset(0, config=TINY)
    out = clf.classify_masks(ds.masks)
    f, v = shape_features(ds.masks)
    ref = clf.classify(f.to(torch.float64), v)
    assert torch.equal(out.label, ref.label) and torch.equal(out.recognised, ref.recognised)
    empty = clf.classify_masks(torch.zeros(2, 1, 32, 32, dtype=torch.bool))
    assert empty.label.tolist() == [-1, -1] and not empty.recognised.any()


def test_default_classifier_recognises_the_pipelines_masks():
    """The shipped model is trained on the pipeline's own segmentation of rendered scenes: on fresh scenes
    (seed 4242, in neither its training seeds nor the evaluation's) it names at least two thirds of the
    targets right, twice chance (its 7 features are invariant to where the target sits and how the image
    is turned, so the image's vertical no longer tells an upright cylinder from a box)."""
    from dkpos.pipeline.commands_classifier import pipeline_view_features

    clf = load_default_classifier()
    assert clf.metadata["features_source"] == "pipeline"
    data = pipeline_view_features(12, 4242, use_cache=False)
    d = clf.classify(data.features, data.valid)
    assert int((d.label == data.labels).sum()) >= 8, (d.label.tolist(), data.labels.tolist())


@pytest.mark.slow
def test_shipped_model_regenerates_bit_for_bit(tmp_path):
    # the --ship run: 2000 + 256 rendered pipeline views (about 10 min on 2 quiet cores without the feature
    # cache), then 1000 trainlm epochs (about 30 s)
    from dkpos.config import default_config_path, load_config
    from dkpos.pipeline.commands_classifier import SHIP_OVERRIDES, train
    from dkpos.recognition import default_classifier_path
    from dkpos.recognition.config import ClassifierTrainConfig

    shipped = Classifier.load(default_classifier_path())
    cfg = load_config(
        ClassifierTrainConfig,
        default_config_path("classifier.yaml"),
        [*SHIP_OVERRIDES, f"out_dir={tmp_path}", "progress=false", "figures=false"],
    )
    train(cfg, echo=None)
    assert (tmp_path / "classifier.pt").read_bytes() == default_classifier_path().read_bytes()
    assert shipped.metadata["test_accuracy"] == Classifier.load(tmp_path / "classifier.pt").metadata["test_accuracy"]


def test_feature_digest_follows_the_feature_code():
    from dkpos.pipeline.commands_classifier import DATA_MODULES
    from dkpos.recognition.fingerprint import feature_source_files

    names = {p.relative_to(p.parents[1]).as_posix() for p in feature_source_files("mask", DATA_MODULES["mask"])}
    assert {"sim/datasets.py", "vision/shape.py", "vision/components.py", "geometry/camera.py"} <= names
    assert not any(n.startswith(("kinematics/", "recognition/", "pipeline/")) for n in names)
    seg = {p.name for p in feature_source_files("segmented", DATA_MODULES["segmented"])}
    assert {"modules.py", "filters.py", "segment.py"} <= seg
    pipe = {p.relative_to(p.parents[1]).as_posix() for p in feature_source_files("pipeline", DATA_MODULES["pipeline"])}
    assert {"sim/views.py", "vision/target.py", "sim/renderer.py", "vision/shape.py"} <= pipe
    assert "sim/datasets.py" not in pipe  # the paper protocol's renderer plays no part
    # without the data's modules: the feature code alone, what a checkpoint's features_digest covers
    code = {p.relative_to(p.parents[1]).as_posix() for p in feature_source_files("pipeline")}
    assert {"vision/target.py", "vision/shape.py"} <= code and not any(n.startswith("sim/") for n in code)
    with pytest.raises(ValueError, match="source"):
        feature_source_files("depth")


def test_ship_flag_trains_on_the_pipeline_masks_with_trainlm(tmp_path, monkeypatch):
    import argparse

    from dkpos.pipeline import commands_classifier as commands

    seen = {}

    def fake_run(cfg, ship=False, echo=print):
        seen["cfg"], seen["ship"] = cfg, ship
        return {"test": {"accuracy": 1.0}}

    monkeypatch.setattr("dkpos.pipeline.commands_classifier.train", fake_run)
    parser = argparse.ArgumentParser()
    commands.add_arguments(parser)
    assert commands.main(parser.parse_args(["--ship", "--out", str(tmp_path)])) == 0
    cfg = seen["cfg"]
    assert seen["ship"] and cfg.data.source == "pipeline" and cfg.optim.method == "trainlm"
    assert cfg.net.coding == "onehot"
    assert commands.main(parser.parse_args(["--ship", "--set", "optim.method=traingdx", "--out", str(tmp_path)])) == 0
    assert seen["cfg"].optim.method == "traingdx"  # --set still overrides
    assert commands.main(parser.parse_args(["--out", str(tmp_path)])) == 0
    assert seen["cfg"].data.source == "protocol" and seen["cfg"].optim.method == "traingdx"
