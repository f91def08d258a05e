"""Recognition: dkpos's traingdx and classifier against a straightforward NumPy implementation.

The peer is the NumPy transcription of MATLAB's traingdx with hand-written
back-propagation used by the exactness test (``tests/recognition/gdx_reference.py``),
so each row times the same work producing the same numbers both ways (the
test checks they agree step for step). Rows:

- traingdx epochs: full-batch training of the paper's 7-20-3-3 net on 900
  samples (the paper's training set size), fixed epoch count, no early stop;
- traingdx (Lightning): the same epochs through the Lightning module and Trainer
  (``engine: lightning``), against the same NumPy loop;
- SGD+momentum epochs: ``torch.optim.SGD`` on the same net (not traingdx: no
  step rejection), to show what the exact algorithm costs over a stock optimizer;
- trainlm epochs: Levenberg-Marquardt (what ``--ship`` trains with) on the same net and
  data against the NumPy transcription of ``tests/recognition/lm_reference.py``;
- classify: scaler + net + decision for a batch of feature vectors;
- the default recognizer, per frame: the RGB-D features of the target's cluster
  (``dkpos.recognition.features3d.rgbd_features``: primitive fits, organized normals and
  curvatures, silhouette) and the net's decision, on simulated 640x480 organized clouds with one
  target cluster each, at batch 1 and 8 (no peer: no library computes these features; the time is
  dkpos's alone).

Run: ``python benchmarks/bench_recognition.py [--quick] [--epochs N] [--repeat R]``.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from dkpos.recognition import Classifier, StopRules, train_gdx  # noqa: E402
from dkpos.recognition.datamodule import ShapeFeatureDataModule, ShapeFeatures  # noqa: E402
from dkpos.recognition.lightning import ClassifierModule  # noqa: E402
from dkpos.recognition.trainlm import LMRules, train_lm  # noqa: E402
from tests.recognition import gdx_reference as ref  # noqa: E402
from tests.recognition import lm_reference as lm_ref  # noqa: E402


def problem(n: int = 1000, seed: int = 0):
    """Shape-feature-like data: 3 classes, 7 features of very different scales."""
    g = torch.Generator().manual_seed(seed)
    y = torch.cat([torch.zeros(6 * n // 10), torch.ones(2 * n // 10), torch.full((2 * n // 10,), 2)]).long()
    centres = torch.tensor([[120, 125, 870, 48, 1.4, 0.5, 0.055], [94, 102, 694, 36, 0.1, 0.8, 0.065],
                            [65, 76, 486, 24, 0.35, 0.99, 0.078]], dtype=torch.float64)  # fmt: skip
    x = centres[y] * (1 + 0.2 * torch.randn(len(y), 7, generator=g, dtype=torch.float64))
    return x, y


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer epochs and repeats")
    ap.add_argument("--epochs", type=int, default=None, help="traingdx epochs per row (default 1000, quick 200)")
    ap.add_argument("--repeat", type=int, default=None, help="best of R runs (default 3, quick 1)")
    args = ap.parse_args(argv)
    epochs = args.epochs or (200 if args.quick else 1000)
    repeat = args.repeat or (1 if args.quick else 3)
    torch.set_num_threads(1)  # a 7-20-3-3 net: one thread is fastest (and the training default)
    x, y = problem()
    data = ShapeFeatures(x, y, torch.ones(len(y), dtype=torch.bool))
    dm = ShapeFeatureDataModule(data, 0.1, 0.0, 0, steps_per_epoch=100)
    dm.setup()
    xtr, ytr = dm.train.features, dm.train.labels
    clf = Classifier(generator=torch.Generator().manual_seed(0), dtype=torch.float64).fit_scaler(xtr)
    xs = clf.scaler(xtr)
    t = clf.coding.encode(ytr, torch.float64)
    init = {k: v.clone() for k, v in clf.net.state_dict().items()}
    ws = [layer.weight.detach().numpy().copy() for layer in clf.net.layers]
    bs = [layer.bias.detach().numpy().copy() for layer in clf.net.layers]
    xs_np, t_np = xs.numpy(), t.numpy()
    rules = StopRules(goal=0.0, epochs=epochs, min_grad=0.0)

    def ours():
        clf.net.load_state_dict(init)
        train_gdx(clf.net, xs, t, rules=rules, restore_best=False)

    def peer():
        ref.traingdx(ws, bs, clf.net.transfer, xs_np, t_np, goal=0.0, epochs=epochs, min_grad=0.0)

    def lightning_run():
        import lightning as L

        m = ClassifierModule(optim={"epochs": epochs, "goal": 0.0, "min_grad": 0.0}, seed=0, log_every=10)
        m.classifier.fit_scaler(xtr)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)
            L.Trainer(
                max_epochs=epochs // 100 + 2, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                enable_model_summary=False, num_sanity_val_steps=0, limit_val_batches=0, accelerator="cpu",
            ).fit(m, train_dataloaders=dm.train_dataloader())  # fmt: skip

    def sgd():
        clf.net.load_state_dict(init)
        opt = torch.optim.SGD(clf.net.parameters(), lr=0.01, momentum=0.8)
        for _ in range(epochs):
            opt.zero_grad()
            loss = torch.nn.functional.mse_loss(clf.net(xs), t)
            loss.backward()
            opt.step()

    lm_epochs = 10 if args.quick else 50
    lm_rules = LMRules(goal=0.0, epochs=lm_epochs, min_grad=0.0)

    def lm_ours():
        clf.net.load_state_dict(init)
        train_lm(clf.net, xs, t, rules=lm_rules)

    def lm_peer():
        lm_ref.trainlm(ws, bs, clf.net.transfer, xs_np, t_np, epochs=lm_epochs)

    xq = torch.cat([x] * 10)  # 10,000 feature vectors
    clf.trained.fill_(True)
    W = [w for w in ws]
    lo = clf.scaler.xoffset.numpy()
    gain = clf.scaler.gain.numpy()
    codes = clf.coding.codes.numpy()
    xq_np = xq.numpy()

    def classify_ours():
        clf.classify(xq)

    def classify_peer():
        a = ref.forward(W, bs, clf.net.transfer, (xq_np - lo) * gain)[-1]
        d = np.linalg.norm(a[:, None, :] - codes[None], axis=2)
        d.argmin(1)

    ours()
    peer()  # warm-up (lazy imports, allocator)
    rows = [
        (f"traingdx {epochs} epochs, 810x7, 7-20-3-3", best_of(ours, repeat), best_of(peer, repeat)),
        (f"traingdx {epochs} epochs via Lightning", best_of(lightning_run, repeat), best_of(peer, repeat)),
        (f"SGD+momentum {epochs} epochs (not traingdx)", best_of(sgd, repeat), best_of(peer, repeat)),
        (f"trainlm {lm_epochs} epochs, 810x7, 7-20-3-3", best_of(lm_ours, repeat), best_of(lm_peer, repeat)),
        ("classify 10,000 feature vectors", best_of(classify_ours, repeat * 3), best_of(classify_peer, repeat * 3)),
    ]
    print(f"{'work':48s} {'dkpos (ms)':>11s} {'NumPy (ms)':>11s} {'ratio':>7s}")
    for name, a, b in rows:
        print(f"{name:48s} {1e3 * a:11.1f} {1e3 * b:11.1f} {a / b:7.2f}")
    print()
    print(f"{'default recognizer (RGB-D), per frame':48s} {'dkpos (ms)':>11s}")
    for name, t in rgbd_rows(repeat):
        print(f"{name:48s} {1e3 * t:11.1f}")
    return 0


def rgbd_frames(n: int = 8, seed: int = 4):
    """``n`` simulated RGB-D target views pasted into full 640x480 organized clouds (NaN elsewhere): the
    cloud, the cluster's mask, the plane, as a segmentation hands them over (objects 0.6-2.5 m away)."""
    from dkpos.sim.views import iter_rgbd_views

    cloud = torch.full((n, 480, 640, 3), float("nan"), dtype=torch.float64)
    mask = torch.zeros(n, 1, 480, 640, dtype=torch.bool)
    up, support = torch.zeros(n, 3, dtype=torch.float64), torch.zeros(n, dtype=torch.float64)
    for b in iter_rgbd_views(n, seed, batch_size=n):
        S = b["mask"].shape[-1]
        for k, i in enumerate(b["index"].tolist()):
            u0, v0 = b["origin"][k].tolist()
            us, vs = slice(max(u0, 0), min(u0 + S, 640)), slice(max(v0, 0), min(v0 + S, 480))
            wu, wv = slice(us.start - u0, us.stop - u0), slice(vs.start - v0, vs.stop - v0)
            cloud[i, vs, us] = b["cloud"][k, wv, wu].double()
            mask[i, :, vs, us] = b["mask"][k, :, wv, wu]
            up[i], support[i] = b["up"][k], b["support"][k]
    return cloud, mask, up, support


def rgbd_rows(repeat: int) -> list[tuple[str, float]]:
    from dkpos.recognition.rgbd import load_rgbd_classifier

    clf = load_rgbd_classifier()
    cloud, mask, up, support = rgbd_frames()
    rows = []
    for B in (1, 8):
        c, m, u, s = cloud[:B], mask[:B], up[:B], support[:B]
        clf.classify_target(m, c, u, s)  # warm-up
        t = best_of(lambda: clf.classify_target(m, c, u, s), repeat * 3)  # noqa: B023
        rows.append((f"features + classify, batch {B}, 640x480 frames", t / B))
    return rows


if __name__ == "__main__":
    sys.exit(main())
