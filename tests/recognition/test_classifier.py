import numpy as np
import pytest
import torch

from dkpos.recognition import Classifier, NotFittedError, StopRules, train_gdx
from dkpos.types import TARGET_CLASSES


def blobs(n_per_class=30, seed=0, dtype=torch.float64):
    """Three well separated Gaussian blobs in 7-D with very different feature scales (like the shape features)."""
    g = torch.Generator().manual_seed(seed)
    centres = torch.tensor([[0.0] * 7, [3.0] * 7, [-3.0, 3.0, -3.0, 3.0, -3.0, 3.0, -3.0]], dtype=dtype)
    scales = torch.tensor([1, 10, 100, 1000, 0.1, 0.01, 5], dtype=dtype)
    labels = torch.arange(3).repeat_interleave(n_per_class)
    x = (centres[labels] + 0.3 * torch.randn(3 * n_per_class, 7, generator=g, dtype=dtype)) * scales + 50
    return x, labels


def trained(coding="paper", epochs=1000):
    x, y = blobs()
    clf = Classifier(coding=coding, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    clf.fit_scaler(x)
    t = clf.coding.encode(y, dtype=torch.float64)
    train_gdx(clf, x, t, rules=StopRules(goal=1e-7, epochs=epochs))
    clf.trained.fill_(True)
    return clf


@pytest.fixture(scope="module")
def clf():
    return trained()


@pytest.mark.parametrize("coding", ["paper", "onehot"])
def test_learns_separable_blobs(coding, clf):
    c = clf if coding == "paper" else trained(coding, epochs=400)
    x, y = blobs(seed=1)
    d = c.classify(x)
    assert (d.label == y).float().mean() >= 0.95
    assert d.label.dtype == torch.int64 and d.recognised.dtype == torch.bool and d.score.shape == (90,)


def test_forward_is_differentiable(clf):
    x, _ = blobs(2, seed=3)
    x = x.requires_grad_(True)
    assert torch.autograd.gradcheck(clf, (x,))


def test_save_load_round_trip(tmp_path, clf):
    path = clf.save(tmp_path / "m.pt", metadata={"seed": 0})
    c2 = Classifier.load(path)
    x, _ = blobs(5, seed=2)
    torch.testing.assert_close(c2(x), clf(x), rtol=0, atol=0)
    assert c2.metadata["seed"] == 0 and c2.class_names == TARGET_CLASSES
    assert c2.spec() == clf.spec()
    # deterministic bytes
    p2 = c2.save(tmp_path / "sub" / "m.pt")
    assert p2.read_bytes() == path.read_bytes()


def test_checkpoint_bytes_do_not_depend_on_object_identity(tmp_path, clf):
    """Equal metadata gives equal bytes whether its strings are shared objects (pickle back-references) or not:
    a model re-saved after loading must stay byte-identical to the one the training script writes."""
    import pickle

    key = "".join(["si", "zes"])  # a str object distinct from the interned "sizes"
    shared = {"net": {"sizes": [7, 20, 3, 3]}, "names": ["sizes", "sizes"], "spec_key": "sizes"}
    distinct = {"net": {key: [7, 20, 3, 3]}, "names": ["".join(["siz", "es"]), key], "spec_key": "".join(["s", "izes"])}
    assert shared == distinct and pickle.dumps(shared) != pickle.dumps(distinct)  # plain pickle differs
    a = (tmp_path / "a.pt", tmp_path / "b.pt")
    clf.save(a[0], metadata={"config": shared})
    clf.save(a[1], metadata={"config": distinct})
    assert a[0].read_bytes() == a[1].read_bytes()
    again = Classifier.load(a[0]).save(tmp_path / "c.pt")  # loaded (unpickled) metadata, saved again
    assert again.read_bytes() == a[0].read_bytes()


def test_float32_inference_of_float64_model_and_back(clf):
    x, y = blobs(5, seed=4)
    np.testing.assert_array_equal(clf.classify(x.float()).label.numpy(), clf.classify(x).label.numpy())
    assert clf.classify(x.float()).score.dtype == torch.float32


def test_valid_mask_rows(clf):
    x, y = blobs(2, seed=5)
    x[1] = float("nan")
    valid = torch.ones(6, dtype=torch.bool)
    valid[1] = False
    d = clf.classify(x, valid)
    assert d.label[1].item() == -1 and not d.recognised[1]
    assert (d.label[valid] == y[valid]).all()


def test_bad_input_errors(tmp_path, clf):
    with pytest.raises(ValueError, match=r"features: expected \(B,7\)"):
        clf.classify(torch.zeros(3, 6, dtype=torch.float64))
    with pytest.raises(ValueError, match="finite"):
        clf.classify(torch.full((2, 7), float("nan"), dtype=torch.float64))
    with pytest.raises(TypeError, match="floating"):
        clf.classify(torch.zeros(2, 7, dtype=torch.int64))
    with pytest.raises(TypeError, match="torch.Tensor"):
        clf.classify(np.zeros((2, 7)))
    with pytest.raises(ValueError, match="rows marked valid"):
        clf.classify(torch.full((2, 7), float("nan")), torch.tensor([True, False]))
    untrained = Classifier()
    with pytest.raises(NotFittedError, match="untrained"):
        untrained.classify(torch.zeros(2, 7))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        Classifier.load(tmp_path / "absent.pt")
    p = untrained.save(tmp_path / "untrained.pt")
    with pytest.raises(NotFittedError, match="untrained"):
        Classifier.load(p)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable"):
        Classifier.load(tmp_path / "junk.pt")
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a dkpos.recognition.Classifier"):
        Classifier.load(tmp_path / "other.pt")
    with pytest.raises(ValueError, match="class_names"):
        Classifier(class_names=("a", "b"))
