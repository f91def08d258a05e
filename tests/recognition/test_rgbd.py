"""The RGB-D recognizer: a classifier's feature set, its checkpoint, the shipped model, its training."""

import json
import warnings

import pytest
import torch

import dkpos.recognition.rgbd as rgbd_module
from dkpos.errors import CheckpointError
from dkpos.recognition import Classifier
from dkpos.recognition.config import ClassifierTrainConfig, RGBDConfig
from dkpos.recognition.datamodule import ShapeFeatures, rgbd_feature_table
from dkpos.recognition.features3d import RGBD_FEATURE_NAMES, rgbd_features
from dkpos.recognition.fingerprint import _fingerprint, feature_fingerprint, fingerprint_matches, probe_clouds
from dkpos.recognition.rgbd import load_rgbd_classifier, rgbd_classifier_path
from dkpos.recognition.rgbd_training import fit_rgbd, rgbd_seed_study, run_rgbd_training, train_adam
from dkpos.vision import FEATURE_NAMES

F = len(RGBD_FEATURE_NAMES)


def blobs(n_per_class=40, seed=0):
    """Three separable Gaussian blobs in the RGB-D features' 21 dimensions, at very different scales (the same
    blobs for every seed, which draws the samples)."""
    centres = torch.randn(3, F, generator=torch.Generator().manual_seed(123), dtype=torch.float64) * 3
    g = torch.Generator().manual_seed(seed)
    scales = torch.logspace(-2, 2, F, dtype=torch.float64)
    y = torch.arange(3).repeat_interleave(n_per_class)
    x = (centres[y] + 0.4 * torch.randn(len(y), F, generator=g, dtype=torch.float64)) * scales
    return ShapeFeatures(x, y, torch.ones(len(y), dtype=torch.bool))


def cfg_for(tmp_path, **rgbd):
    cfg = ClassifierTrainConfig()
    cfg.out_dir = str(tmp_path)
    cfg.rgbd = RGBDConfig(**{"epochs": 300, **rgbd})
    return cfg


def test_the_feature_set_is_part_of_the_checkpoint(tmp_path):
    clf = Classifier(sizes=(F, 8, 3), transfer=("tansig", "purelin"), coding="onehot", feature_set="rgbd")
    assert clf.feature_set == "rgbd" and clf.feature_names == RGBD_FEATURE_NAMES and clf.num_features == F
    assert Classifier().feature_names == FEATURE_NAMES
    clf.fit_scaler(blobs().features)
    clf.trained.fill_(True)
    path = clf.save(tmp_path / "m.pt")
    back = Classifier.load(path)
    assert back.feature_set == "rgbd" and back.metadata["feature_set"] == "rgbd"
    x = blobs(3, seed=1).features
    torch.testing.assert_close(back(x), clf(x), rtol=0, atol=0)
    with pytest.raises(ValueError, match="sizes"):
        Classifier(feature_set="rgbd")  # 7 inputs for 21 features
    with pytest.raises(ValueError, match="feature_set"):
        Classifier(feature_set="depth")
    # a checkpoint whose feature set does not fit its net, or is unknown, is refused before anything is built
    payload = torch.load(path, weights_only=True)
    payload["metadata"]["feature_set"] = "paper"
    with pytest.raises(CheckpointError, match="spec.sizes"):
        Classifier.from_payload(payload)
    payload["metadata"]["feature_set"] = "lidar"
    with pytest.raises(CheckpointError, match="metadata.feature_set"):
        Classifier.from_payload(payload)


def test_extraction_follows_the_feature_set():
    cloud, mask, up, support = probe_clouds()
    clf = Classifier(sizes=(F, 8, 3), transfer=("tansig", "purelin"), coding="onehot", feature_set="rgbd")
    f, v = clf.extract_features(mask, cloud, up, support)
    ref, ref_v = rgbd_features(cloud, mask, up, support)
    torch.testing.assert_close(f, ref, rtol=0, atol=0)
    assert torch.equal(v, ref_v)
    with pytest.raises(ValueError, match="cloud"):
        clf.extract_features(mask)
    with pytest.raises(ValueError, match="classify_target"):
        clf.classify_masks(mask)
    paper = Classifier()
    f7, _ = paper.extract_features(mask)
    assert f7.shape == (mask.shape[0], 7)


def test_fingerprint_of_the_rgbd_features():
    fp = feature_fingerprint("rgbd")
    cloud, mask, up, support = probe_clouds()
    f, v = rgbd_features(cloud, mask, up, support)
    assert fp.shape == (6, 1 + F) and torch.equal(fp[:, 0], v.to(torch.float64))
    torch.testing.assert_close(fp[:, 1:], f, rtol=0, atol=0)
    assert torch.equal(probe_clouds()[0].nan_to_num(7.0), cloud.nan_to_num(7.0))  # fixed probes


def test_the_shipped_rgbd_model_loads_and_is_not_stale(monkeypatch):
    _fingerprint.cache_clear()
    monkeypatch.setattr(rgbd_module, "_STALE_WARNED", False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        clf = load_rgbd_classifier()
    assert clf.feature_set == "rgbd" and clf.is_trained and clf.coding.kind == "onehot"
    assert fingerprint_matches(clf.metadata["features_fingerprint"], feature_fingerprint("rgbd"))
    assert clf.metadata["regenerate"] == "python train/train_classifier.py --rgbd --ship"
    assert rgbd_classifier_path().name == "rgbd_classifier.pt"


def test_a_feature_change_warns_once(monkeypatch):
    _fingerprint.cache_clear()
    monkeypatch.setattr(rgbd_module, "_STALE_WARNED", False)
    real = rgbd_features

    def taller(*args, **kwargs):
        f, v = real(*args, **kwargs)
        f = f.clone()
        f[:, 0] *= 1.01
        return f, v

    monkeypatch.setattr("dkpos.recognition.features3d.rgbd_features", taller)
    try:
        with pytest.warns(UserWarning, match="--rgbd --ship"):
            load_rgbd_classifier()
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            load_rgbd_classifier()  # once per process
    finally:
        _fingerprint.cache_clear()


def test_a_paper_checkpoint_is_not_an_rgbd_model(tmp_path, monkeypatch):
    clf = Classifier().fit_scaler(torch.rand(10, 7, dtype=torch.float64))
    clf.trained.fill_(True)
    path = clf.save(tmp_path / "paper.pt")
    monkeypatch.setattr(rgbd_module, "rgbd_classifier_path", lambda: path)
    with pytest.raises(CheckpointError, match="not an RGB-D one"):
        load_rgbd_classifier()


def test_adam_fits_separable_blobs():
    data = blobs()
    clf = Classifier(sizes=(F, 16, 3), transfer=("tansig", "purelin"), coding="onehot", feature_set="rgbd",
                     generator=torch.Generator().manual_seed(0), dtype=torch.float64)  # fmt: skip
    clf.fit_scaler(data.features)
    t = clf.coding.encode(data.labels, torch.float64)
    hist = train_adam(clf.net, clf.scaler(data.features), t, epochs=200, lr=0.01, lr_final=1e-3)
    assert len(hist) == 201 and hist[-1] < 0.1 * hist[0]
    clf.trained.fill_(True)
    other = blobs(seed=1)
    assert bool((clf.classify(other.features).label == other.labels).all())
    with pytest.raises(ValueError, match="lr_final"):
        train_adam(clf.net, clf.scaler(data.features), t, epochs=2, lr=0.01, lr_final=0.1)


@pytest.mark.parametrize("method", ["adam", "traingdx"])
def test_fit_is_deterministic_and_learns(tmp_path, method):
    cfg = cfg_for(tmp_path, method=method)
    cfg.optim.epochs = 300
    data = blobs()
    dm, clf, info = fit_rgbd(cfg, data)
    _, clf2, _ = fit_rgbd(cfg, data)
    for a, b in zip(clf.state_dict().values(), clf2.state_dict().values()):
        assert torch.equal(a, b)
    assert int(dm.test.labels.numel()) == 12 and info["epochs"] <= 300
    assert bool((clf.classify(dm.test.features).label == dm.test.labels).all())


def test_a_run_writes_its_checkpoint_and_report(tmp_path, monkeypatch):
    shipped = tmp_path / "shipped" / "rgbd_classifier.pt"
    monkeypatch.setattr("dkpos.recognition.rgbd_training.rgbd_classifier_path", lambda: shipped)
    cfg = cfg_for(tmp_path / "run")
    report = run_rgbd_training(cfg, blobs(), blobs(10, seed=5), ship=True, echo=None)
    assert report["test"]["accuracy"] == 1.0 and report["fresh"]["accuracy"] == 1.0
    assert report["fresh"]["seed"] == cfg.rgbd.fresh_seed
    saved = json.loads((tmp_path / "run" / "report.json").read_text())
    assert saved["num_train"] + saved["num_test"] == 120
    back = Classifier.load(tmp_path / "run" / "rgbd_classifier.pt")
    assert back.feature_set == "rgbd" and back.metadata["method"] == "adam"
    assert shipped.read_bytes() == (tmp_path / "run" / "rgbd_classifier.pt").read_bytes()
    study = rgbd_seed_study(cfg, [0, 1], blobs(), blobs(10, seed=5), echo=None)
    assert [r["seed"] for r in study["rows"]] == [0, 1] and study["summary"]["fresh_min"] == 1.0


def test_feature_table_of_rendered_batches_is_in_view_order():
    cloud, mask, up, support = probe_clouds()
    order = torch.tensor([3, 0, 5, 1, 4, 2])
    batches = [
        {"cloud": cloud[:3], "mask": mask[:3], "up": up[:3], "support": support[:3],
         "label": torch.tensor([0, 1, 2]), "index": order[:3]},
        {"cloud": cloud[3:], "mask": mask[3:], "up": up[3:], "support": support[3:],
         "label": torch.tensor([2, 0, 1]), "index": order[3:]},
    ]  # fmt: skip
    table = rgbd_feature_table(batches)
    f, _ = rgbd_features(cloud, mask, up, support)
    inv = torch.argsort(order)
    torch.testing.assert_close(table.features, f[inv], rtol=1e-9, atol=1e-12)
    assert table.labels.tolist() == torch.tensor([0, 1, 2, 2, 0, 1])[inv].tolist()
    assert table.kind_id.tolist() == list(range(6))


def test_the_command_trains_the_rgbd_model(tmp_path, monkeypatch):
    import argparse

    from dkpos.pipeline import commands_classifier as commands

    seen = {}

    def fake_data(cfg, progress=None):
        seen["cfg"] = cfg
        return blobs(), blobs(10, seed=3)

    monkeypatch.setattr(commands, "rgbd_data", fake_data)
    monkeypatch.setattr("dkpos.recognition.rgbd_training.rgbd_classifier_path", lambda: tmp_path / "shipped.pt")
    parser = argparse.ArgumentParser()
    commands.add_arguments(parser)
    args = ["--rgbd", "--ship", "--out", str(tmp_path / "run"), "--set", "rgbd.epochs=200", "--no-progress"]
    assert commands.main(parser.parse_args(args)) == 0
    cfg = seen["cfg"]
    assert cfg.data.source == "protocol" and cfg.optim.method == "traingdx"  # --ship's paper-mode overrides stay off
    assert (tmp_path / "shipped.pt").is_file() and (tmp_path / "run" / "rgbd_classifier.pt").is_file()
    assert commands.main(parser.parse_args(["--rgbd", "--seeds", "0-1", "--out", str(tmp_path / "study"),
                                            "--set", "rgbd.epochs=100"])) == 0  # fmt: skip
    assert len(json.loads((tmp_path / "study" / "seed_study.json").read_text())["rows"]) == 2
