"""The behavioural stale-model check: features of fixed probes, stored in the checkpoint, compared at load."""

import math
import warnings

import pytest
import torch

import dkpos.recognition.classifier as classifier_module
import dkpos.vision
from dkpos.config import to_dict
from dkpos.pipeline.config import PipelineConfig
from dkpos.recognition import Classifier, load_default_classifier
from dkpos.recognition.fingerprint import (
    PROBE_SIZE,
    _fingerprint,
    feature_fingerprint,
    fingerprint_matches,
    probe_images,
    probe_masks,
    source_digest,
)
from dkpos.vision import shape_features

PIPELINE_SEGMENT = PipelineConfig().vision.segment


@pytest.fixture
def fresh_check(monkeypatch):
    """A clean slate: no cached fingerprint, no warning given yet (restored afterwards)."""
    _fingerprint.cache_clear()
    monkeypatch.setattr(classifier_module, "_STALE_WARNED", False)
    yield
    _fingerprint.cache_clear()


def test_probes_are_fixed_closed_form_shapes():
    m = probe_masks()
    assert m.shape == (16, 1, PROBE_SIZE, PROBE_SIZE) and m.dtype == torch.bool
    assert torch.equal(m, probe_masks())  # no randomness
    area = m.flatten(1).sum(1)
    # the axis-aligned rectangle |x| <= 30, |y| <= 12 about the half-integer centre 47.5: 60 x 24 pixel centres
    assert int(area[0]) == 60 * 24 and int(area[1]) == 60 * 24
    # the disc of radius 40: pi r^2 within the lattice-count error (Gauss circle problem, O(r))
    assert abs(int(area[11]) - math.pi * 40**2) < 4 * 40
    assert int(area[14]) == 1 and int(area[15]) == 0  # a single pixel, an empty mask
    img = probe_images()
    assert img.shape == (16, 3, PROBE_SIZE, PROBE_SIZE) and img.dtype == torch.uint8
    assert torch.equal(img, probe_images())
    gray = img.double().mean(1, keepdim=True)
    assert gray[m].mean() < 80 < 150 < gray[~m].mean()  # dark targets on a light table


def test_fingerprint_is_the_features_of_the_probes(fresh_check):
    fp = feature_fingerprint("mask")
    f, v = shape_features(probe_masks())
    assert fp.shape == (16, 8) and fp.dtype == torch.float64
    assert torch.equal(fp[:, 0], v.to(torch.float64))
    torch.testing.assert_close(fp[v, 1:], f[v].to(torch.float64), rtol=0, atol=0)
    assert fp[~v, 1:].abs().sum() == 0  # the empty mask
    for source in ("pipeline", "segmented"):
        other = feature_fingerprint(source, PIPELINE_SEGMENT)
        assert other.shape == (16, 8) and torch.isfinite(other).all()
        assert not torch.equal(other, fp)  # segmenting the RGB probes is part of what they measure
    with pytest.raises(ValueError, match="source"):
        feature_fingerprint("depth")
    with pytest.raises(ValueError, match="segment"):  # the pipeline source says which segmentation
        feature_fingerprint("pipeline")


def test_fingerprint_matches_tolerance_and_shape():
    fp = feature_fingerprint("mask")
    assert fingerprint_matches(fp.tolist(), fp)
    assert fingerprint_matches(fp * (1 + 1e-7), fp)  # float32 rounding of a sum in another order
    bumped = fp.clone()
    bumped[3, 2] *= 1.001  # one perimeter 0.1% longer: a changed definition
    assert not fingerprint_matches(bumped, fp)
    assert not fingerprint_matches(fp[:-1], fp)  # another probe set
    assert not fingerprint_matches("not a fingerprint", fp)
    assert not fingerprint_matches([[1.0, 2.0], [3.0]], fp)  # ragged


def test_shipped_model_is_not_stale(fresh_check):
    clf = load_default_classifier()
    # trained on the pipeline's own segmentation, which its checkpoint records
    assert clf.metadata["features_segment"] == to_dict(PIPELINE_SEGMENT)
    assert fingerprint_matches(clf.metadata["features_fingerprint"], feature_fingerprint("pipeline", PIPELINE_SEGMENT))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_default_classifier()
        load_default_classifier(segment=PIPELINE_SEGMENT)


def test_a_caller_whose_segmentation_differs_is_warned(fresh_check):
    from dataclasses import replace

    with pytest.warns(UserWarning, match="regenerate it"):
        load_default_classifier(segment=replace(PIPELINE_SEGMENT, reclaim_edges=0))  # the rims stay off


def test_an_edit_that_keeps_the_features_does_not_warn(fresh_check, monkeypatch):
    # any edit of the feature code's sources changes their digest; the features stay the same
    monkeypatch.setattr("dkpos.recognition.fingerprint.source_digest", lambda source="mask", data_modules=(): "0" * 16)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_default_classifier()


def test_a_real_feature_change_warns_once(fresh_check, monkeypatch):
    real = dkpos.vision.shape_features

    def longer_perimeter(mask, *args, **kwargs):
        f, v = real(mask, *args, **kwargs)
        f = f.clone()
        f[:, 1] = f[:, 1] * 1.01  # a changed perimeter rule
        return f, v

    monkeypatch.setattr(dkpos.vision, "shape_features", longer_perimeter)
    with pytest.warns(UserWarning, match="regenerate it"):
        load_default_classifier()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_default_classifier()  # once per process


def test_checkpoint_without_fingerprint_falls_back_to_the_source_digest(fresh_check, tmp_path, monkeypatch):
    clf = load_default_classifier()
    meta = {k: v for k, v in clf.metadata.items() if k != "features_fingerprint"}
    meta["features_digest"] = source_digest("pipeline")  # today's sources
    old = Classifier(**clf.spec())
    old.load_state_dict(clf.state_dict())
    old.metadata = meta
    path = old.save(tmp_path / "old.pt")
    monkeypatch.setattr(classifier_module, "default_classifier_path", lambda: path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_default_classifier()  # the digests agree
    monkeypatch.setattr("dkpos.recognition.fingerprint.source_digest", lambda source="mask", data_modules=(): "0" * 16)
    with pytest.warns(UserWarning, match="regenerate it"):
        load_default_classifier()
