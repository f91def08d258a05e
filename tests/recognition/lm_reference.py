"""A straightforward NumPy re-implementation of MATLAB's trainlm (Levenberg-Marquardt) with a hand-written
per-sample Jacobian, independent of torch autograd / torch.func. Used by the tests."""

from __future__ import annotations

import numpy as np

from .gdx_reference import forward, pack, unpack


def jacobian(weights, biases, transfer, x):
    """Errors' Jacobian ``(N*S, P)`` (rows sample-major, columns in :func:`pack` order) of the outputs."""
    a = forward(weights, biases, transfer, x)
    N, S = a[-1].shape
    cols = []
    for k in range(S):
        delta = np.zeros((N, S))
        delta[:, k] = 1.0  # d out_k / d a_M, per sample
        per_layer = [None] * len(weights)
        for m in range(len(weights) - 1, -1, -1):
            tf = transfer[m]
            if tf == "logsig":
                delta = delta * a[m + 1] * (1.0 - a[m + 1])
            elif tf == "tansig":
                delta = delta * (1.0 - a[m + 1] ** 2)
            gW = delta[:, :, None] * a[m][:, None, :]  # (N,S_m,R_m)
            per_layer[m] = np.concatenate([gW.reshape(N, -1), delta], axis=1)
            delta = delta @ weights[m]
        cols.append(np.concatenate(per_layer, axis=1))  # (N,P) for output k
    return np.stack(cols, axis=1).reshape(N * S, -1)


def trainlm(weights, biases, transfer, x, t, *, mu=1e-3, mu_dec=0.1, mu_inc=10.0, mu_max=1e10, epochs=20, cond=False):
    """Record per epoch: perf, mu, the parameter vector X (after the epoch's accepted step), whether a step was
    accepted, and per trial step (one list per epoch, the accepted trial last) its perf (``trials``) and, with
    ``cond`` (an SVD per trial, left out of timings), the 2-norm condition number of the ``J'J + mu I`` it solved
    (``cond``). Stops, as trainlm does, once mu passes mu_max."""
    shapes = [W.shape for W in weights]
    X = pack(weights, biases)
    rec = {"perf": [], "mu": [], "X": [], "accepted": [], "trials": [], "cond": []}

    def errors(X):
        w, b = unpack(X, shapes)
        return (forward(w, b, transfer, x)[-1] - t).ravel()

    e = errors(X)
    perf = float(np.mean(e**2))
    for _ in range(epochs):
        rec["perf"].append(perf)
        rec["mu"].append(mu)
        w, b = unpack(X, shapes)
        J = jacobian(w, b, transfer, x)
        JtJ, g = J.T @ J, J.T @ e
        accepted, trials, conds = False, [], []
        while mu <= mu_max:
            A = JtJ + mu * np.eye(X.size)
            if cond:
                conds.append(float(np.linalg.cond(A)))
            dX = -np.linalg.solve(A, g)
            e2 = errors(X + dX)
            p2 = float(np.mean(e2**2))
            trials.append(p2)
            if p2 < perf:
                X, e, perf = X + dX, e2, p2
                mu *= mu_dec
                accepted = True
                break
            mu *= mu_inc
        rec["X"].append(X.copy())
        rec["accepted"].append(accepted)
        rec["trials"].append(trials)
        if cond:
            rec["cond"].append(conds)
        if not accepted:
            break
    rec["perf"].append(perf)
    rec["mu"].append(mu)
    return rec
