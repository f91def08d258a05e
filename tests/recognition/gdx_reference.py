"""A straightforward NumPy re-implementation of traingdx (REFERENCE.md pseudo-code) with hand-written
back-propagation, independent of torch autograd. Used by the tests and by benchmarks/bench_recognition.py."""

from __future__ import annotations

import numpy as np


def logsig(n):
    return 1.0 / (1.0 + np.exp(-n))


def forward(weights, biases, transfer, x):
    """x (N,R) -> list of layer outputs a_0 = x, a_1, ..., a_M (each (N,S_m))."""
    a = [x]
    for W, b, tf in zip(weights, biases, transfer):
        n = a[-1] @ W.T + b
        if tf == "logsig":
            a.append(logsig(n))
        elif tf == "tansig":
            a.append(np.tanh(n))
        elif tf == "purelin":
            a.append(n)
        else:
            raise ValueError(tf)
    return a


def perf_and_grad(weights, biases, transfer, x, t):
    """MSE over outputs x samples and its gradient (dW, db) by back-propagation."""
    a = forward(weights, biases, transfer, x)
    e = a[-1] - t
    perf = float(np.mean(e**2))
    delta = 2.0 * e / e.size  # d perf / d a_M
    gW, gb = [None] * len(weights), [None] * len(weights)
    for m in range(len(weights) - 1, -1, -1):
        tf = transfer[m]
        if tf == "logsig":
            delta = delta * a[m + 1] * (1.0 - a[m + 1])
        elif tf == "tansig":
            delta = delta * (1.0 - a[m + 1] ** 2)
        gW[m] = delta.T @ a[m]
        gb[m] = delta.sum(axis=0)
        delta = delta @ weights[m]
    return perf, gW, gb


def pack(weights, biases):
    return np.concatenate([np.concatenate([W.ravel(), b.ravel()]) for W, b in zip(weights, biases)])


def unpack(X, shapes):
    weights, biases, i = [], [], 0
    for S, R in shapes:
        weights.append(X[i : i + S * R].reshape(S, R))
        i += S * R
        biases.append(X[i : i + S].copy())
        i += S
    return weights, biases


def traingdx(
    weights,
    biases,
    transfer,
    x,
    t,
    *,
    lr=0.01,
    lr_inc=1.05,
    lr_dec=0.7,
    mc=0.8,
    max_perf_inc=1.04,
    goal=1e-7,
    epochs=10000,
    min_grad=1e-5,
):
    """The traingdx pseudo-code of REFERENCE.md, literally. Returns a per-epoch record."""
    shapes = [W.shape for W in weights]
    X = pack(weights, biases)

    def evaluate(X):
        w, b = unpack(X, shapes)
        perf, gW, gb = perf_and_grad(w, b, transfer, x, t)
        return perf, -pack(gW, gb)

    perf, gX = evaluate(X)
    dX = lr * gX
    rec = {"X": [X.copy()], "perf": [perf], "lr": [lr], "grad_norm": [np.linalg.norm(gX)], "accepted": []}
    rec["trial_perf"] = []
    epoch = 0
    while True:
        if perf <= goal or epoch == epochs or np.linalg.norm(gX) <= min_grad:
            break
        dX = mc * dX + (1 - mc) * lr * gX
        X2 = X + dX
        perf2, gX2 = evaluate(X2)
        rec["trial_perf"].append(perf2)
        if perf2 / perf > max_perf_inc:
            lr = lr * lr_dec
            dX = lr * gX
            rec["accepted"].append(False)
        else:
            if perf2 < perf:
                lr = lr * lr_inc
            X, perf, gX = X2, perf2, gX2
            rec["accepted"].append(True)
        epoch += 1
        rec["X"].append(X.copy())
        rec["perf"].append(perf)
        rec["lr"].append(lr)
        rec["grad_norm"].append(np.linalg.norm(gX))
    return rec
