import json
import logging
import warnings

import lightning as L
import numpy as np
import pytest
import torch

from dkpos.config import load_config, to_dict
from dkpos.pipeline.commands_classifier import write_figures
from dkpos.pipeline.config import PipelineConfig
from dkpos.recognition import Classifier, StopRules, train_gdx
from dkpos.recognition.config import ClassifierTrainConfig
from dkpos.recognition.datamodule import ShapeFeatureDataModule, ShapeFeatures, stratified_split
from dkpos.recognition.evaluation import confusion_matrix
from dkpos.recognition.lightning import ClassifierModule, SaveBestClassifier
from dkpos.recognition.training import run_training, train_classifier

from .test_classifier import blobs


def table(n=(60, 20, 20), seed=0):
    x, _ = blobs(max(n), seed=seed)
    parts = [torch.arange(k * max(n), k * max(n) + m) for k, m in enumerate(n)]
    idx = torch.cat(parts)
    x = x[idx]
    y = torch.cat([torch.full((m,), k) for k, m in enumerate(n)])
    return ShapeFeatures(x, y, torch.ones(len(y), dtype=torch.bool))


def short_cfg(tmp_path, engine="lightning", epochs=60, **kw):
    cfg = load_config(
        ClassifierTrainConfig,
        None,
        [
            f"out_dir={tmp_path}",
            f"engine={engine}",
            f"optim.epochs={epochs}",
            "progress=false",
            "steps_per_epoch=16",
            "data.robustness_seed=null",
        ],
    )
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


def test_stratified_split_matches_paper_counts():
    y = torch.cat([torch.zeros(600), torch.ones(200), torch.full((200,), 2)]).long()
    tr, va, te = stratified_split(y, 0.1, 0.0, torch.Generator().manual_seed(0))
    assert torch.bincount(y[tr]).tolist() == [540, 180, 180]
    assert torch.bincount(y[te]).tolist() == [60, 20, 20]
    assert va.numel() == 0
    assert torch.equal(torch.sort(torch.cat([tr, te])).values, torch.arange(1000))
    tr2, va2, te2 = stratified_split(y, 0.1, 0.1, torch.Generator().manual_seed(0))
    assert torch.bincount(y[va2]).tolist() == [60, 20, 20]
    assert len(set(tr2.tolist()) | set(va2.tolist()) | set(te2.tolist())) == 1000
    _, _, te3 = stratified_split(y, 0.1, 0.0, torch.Generator().manual_seed(1))
    assert not torch.equal(te, te3)
    with pytest.raises(ValueError, match="fraction"):
        stratified_split(y, 0.6, 0.5)
    with pytest.raises(TypeError, match="integer"):
        stratified_split(y.float())


def test_confusion_matrix_matches_bruteforce(rng):
    a = rng.integers(0, 3, 200)
    p = rng.integers(-1, 3, 200)
    ref = np.zeros((3, 3), int)
    for i, j in zip(a, p):
        if j >= 0:
            ref[i, j] += 1
    np.testing.assert_array_equal(confusion_matrix(torch.from_numpy(a), torch.from_numpy(p), 3).numpy(), ref)


def test_datamodule_drops_invalid_rows_and_serves_full_batches():
    t = table()
    t.valid[3] = False
    t.features[5, 2] = float("nan")
    dm = ShapeFeatureDataModule(t, 0.1, 0.0, 0, steps_per_epoch=3)
    dm.setup()
    assert dm.num_dropped == 2
    batches = list(dm.train_dataloader())
    assert len(batches) == 3 and all(b[0] is dm.train.features for b in batches)
    assert dm.train.labels.numel() + dm.test.labels.numel() == 98
    with pytest.raises(ValueError, match="steps_per_epoch"):
        ShapeFeatureDataModule(t, steps_per_epoch=0)


def test_lightning_and_plain_engines_give_identical_nets(tmp_path):
    t = table()
    dm1 = ShapeFeatureDataModule(t, 0.1, 0.0, 0)
    dm2 = ShapeFeatureDataModule(t, 0.1, 0.0, 0)
    a = train_classifier(dm1, short_cfg(tmp_path / "a", "lightning", 50), progress=False)
    b = train_classifier(dm2, short_cfg(tmp_path / "b", "plain", 50), progress=False)
    assert a.epochs == b.epochs == 50 and a.stop_reason == b.stop_reason == "epochs"
    assert a.history.perf == b.history.perf and a.history.tperf == b.history.tperf
    assert a.history.accepted == b.history.accepted
    for (k, va), (_, vb) in zip(a.classifier.state_dict().items(), b.classifier.state_dict().items()):
        assert torch.equal(va, vb), k
    assert a.classifier.is_trained and b.classifier.is_trained


def test_lightning_module_matches_train_gdx_with_validation_stop(tmp_path):
    # validation targets that disagree with training: max_fail stops and the best net is restored
    t = table((30, 10, 10))
    dm = ShapeFeatureDataModule(t, 0.2, 0.2, 0)
    dm.setup()
    m = ClassifierModule(optim={"epochs": 400, "goal": 0.0, "max_fail": 3}, seed=1)
    m.classifier.fit_scaler(dm.train.features)
    wrong_val = (dm.val.features, (dm.val.labels + 1) % 3)
    m.set_monitor(val=wrong_val, test=(dm.test.features, dm.test.labels))
    ref = Classifier(generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    ref.fit_scaler(dm.train.features)
    enc = ref.coding.encode
    res = train_gdx(
        ref.net,
        ref.scaler(dm.train.features),
        enc(dm.train.labels, torch.float64),
        rules=StopRules(goal=0.0, epochs=400, max_fail=3),
        val=(ref.scaler(wrong_val[0]), enc(wrong_val[1], torch.float64)),
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)
        trainer = L.Trainer(
            max_epochs=500,
            logger=False,
            enable_checkpointing=False,
            enable_progress_bar=False,
            enable_model_summary=False,
            num_sanity_val_steps=0,
            limit_val_batches=0,
            callbacks=[SaveBestClassifier(tmp_path / "best.pt", {"run": "test"})],
        )
        trainer.fit(m, train_dataloaders=dm.train_dataloader())
    assert m.stop_reason == res.stop_reason == "max_fail"
    assert m.history.vperf == res.history.vperf
    assert m.tracker.best_epoch == res.best_epoch
    for pa, pb in zip(m.classifier.net.parameters(), ref.net.parameters()):
        assert torch.equal(pa, pb)
    saved = Classifier.load(tmp_path / "best.pt")
    assert saved.metadata["run"] == "test" and saved.metadata["stop_reason"] == "max_fail"
    torch.testing.assert_close(saved(dm.test.features), m.classifier(dm.test.features), rtol=0, atol=0)


def test_run_training_end_to_end_on_a_feature_table(tmp_path, capsys):
    cfg = short_cfg(tmp_path, "lightning", 120)
    cfg.figures = True
    report = run_training(cfg, data=table(), robustness_data=table(seed=7), plot=write_figures)
    out = capsys.readouterr().out
    assert "actual \\ predicted" in out and "recognition rate" in out and "Robustness" in out
    assert report["num_train"] == 90 and report["num_test"] == 10
    assert (tmp_path / "fig10_mse.png").stat().st_size > 1000
    assert (tmp_path / "fig11_test_predictions.png").stat().st_size > 1000
    assert json.loads((tmp_path / "report.json").read_text())["epochs"] == report["epochs"]
    assert (tmp_path / "logs" / "metrics.csv").is_file()
    clf = Classifier.load(tmp_path / "classifier.pt")
    assert clf.metadata["epochs"] == report["epochs"]
    assert sum(c for c, _ in report["test"]["correct"].values()) == round(report["test"]["accuracy"] * 10)


def test_training_is_bit_for_bit_reproducible(tmp_path):
    r1 = run_training(short_cfg(tmp_path / "1", "lightning", 40), data=table(), echo=None)
    r2 = run_training(short_cfg(tmp_path / "2", "lightning", 40), data=table(), echo=None)
    b1 = (tmp_path / "1" / "classifier.pt").read_bytes()
    b2 = (tmp_path / "2" / "classifier.pt").read_bytes()
    assert r1["epochs"] == r2["epochs"] == 40
    assert b1 == b2
    r3 = run_training(short_cfg(tmp_path / "3", "plain", 40, seed=5), data=table(), echo=None)
    assert (tmp_path / "3" / "classifier.pt").read_bytes() != b1
    assert r3["epochs"] == 40


def test_run_training_with_trainlm_and_pipeline_source(tmp_path):
    cfg = short_cfg(tmp_path, "lightning", 5)
    cfg.optim.method = "trainlm"
    cfg.optim.lm_epochs = 15
    cfg.data.source = "pipeline"
    segment = PipelineConfig().vision.segment
    with pytest.raises(ValueError, match="segment"):  # a pipeline-source model records its segmentation
        run_training(cfg, data=table(), echo=None)
    report = run_training(cfg, data=table(), robustness_data=table(seed=7), segment=segment, echo=None)
    assert report["data_source"] == "pipeline" and report["epochs"] <= 15
    assert report["train"]["accuracy"] >= 0.95  # the blobs are separable; 15 LM epochs fit them
    clf = Classifier.load(tmp_path / "classifier.pt")
    assert clf.metadata["features_source"] == "pipeline" and clf.metadata["config"]["optim"]["method"] == "trainlm"
    assert clf.metadata["features_segment"] == to_dict(segment)
    # Levenberg-Marquardt lowers the MSE at every accepted epoch: the best net is the last
    saved = json.loads((tmp_path / "report.json").read_text())
    assert saved["best_epoch"] == saved["epochs"]
    cfg.optim.method = "sgd"
    with pytest.raises(ValueError, match="optim.method"):
        run_training(cfg, data=table(), robustness_data=table(seed=7), segment=segment, echo=None)
    cfg.optim.method = "trainlm"
    cfg.data.source = "depth"
    with pytest.raises(ValueError, match="data.source"):
        run_training(cfg, data=table(), echo=None)


def test_parse_seeds():
    from dkpos.recognition.study import parse_seeds

    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("3, 0-2,2,7") == [3, 0, 1, 2, 7]
    assert parse_seeds("11") == [11]
    for bad in ("", "a", "4-2", "-1", "1-x", ","):
        with pytest.raises(ValueError, match="seeds"):
            parse_seeds(bad)


def test_seed_study_rows_are_the_single_runs(tmp_path, capsys):
    from dkpos.recognition.evaluation import evaluate
    from dkpos.recognition.study import seed_study

    cfg = short_cfg(tmp_path, "lightning", 30)
    data, fresh = table(), table(seed=7)
    study = seed_study(cfg, [0, 3], data=data, fresh=fresh)
    out = capsys.readouterr().out
    assert "Seed study" in out and "mean" in out and out.count("%") >= 6
    rows = study["rows"]
    assert [r["seed"] for r in rows] == [0, 3] and all(r["epochs"] == 30 for r in rows)
    assert json.loads((tmp_path / "seed_study.json").read_text())["summary"] == study["summary"]
    for r in rows:  # each row is what a single run from that seed gives
        cfg_one = short_cfg(tmp_path / f"one{r['seed']}", "plain", 30, seed=r["seed"])
        dm = ShapeFeatureDataModule(data, 0.1, 0.0, 0)
        run = train_classifier(dm, cfg_one, progress=False)
        assert r["final_train_mse"] == float(run.history.perf[-1])
        assert r["test_accuracy"] == evaluate(run.classifier, dm.test).accuracy
        assert r["fresh_accuracy"] == evaluate(run.classifier, fresh).accuracy
        assert sum(c for c, _ in r["test_correct"].values()) == round(r["test_accuracy"] * 10)
    acc = [r["test_accuracy"] for r in rows]
    s = study["summary"]
    assert s["test_mean"] == pytest.approx(sum(acc) / 2) and s["test_min"] == min(acc) and s["test_max"] == max(acc)
    assert s["seeds_reaching_99"] == sum(a >= 0.99 for a in acc)
    assert rows[0]["final_train_mse"] != rows[1]["final_train_mse"]  # the seed matters, the rest is fixed
    with pytest.raises(ValueError, match="seeds"):
        seed_study(cfg, [], data=data)


def test_seeds_flag_runs_the_study(tmp_path, monkeypatch):
    import argparse

    from dkpos.pipeline import commands_classifier as commands

    seen = {}

    def fake_study(cfg, seeds, echo=print):
        seen["cfg"], seen["seeds"] = cfg, seeds
        return {"summary": {"test_mean": 0.5}}

    monkeypatch.setattr("dkpos.pipeline.commands_classifier.study", fake_study)
    parser = argparse.ArgumentParser()
    commands.add_arguments(parser)
    assert commands.main(parser.parse_args(["--seeds", "0-2", "--out", str(tmp_path)])) == 0
    assert seen["seeds"] == [0, 1, 2] and seen["cfg"].optim.method == "traingdx"
    assert commands.main(parser.parse_args(["--seeds", "x"])) == 2
    assert commands.main(parser.parse_args(["--seeds", "0-2", "--ship"])) == 2
