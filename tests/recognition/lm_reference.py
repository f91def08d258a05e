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


def trainlm(weights, biases, transfer, x, t, *, mu=1e-3, mu_dec=0.1, mu_inc=10.0, mu_max=1e10, epochs=20):
    """Record per epoch: perf, mu, the parameter vector X (after the epoch's accepted step)."""
    shapes = [W.shape for W in weights]
    X = pack(weights, biases)
    rec = {"perf": [], "mu": [], "X": []}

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
        while mu <= mu_max:
            dX = -np.linalg.solve(JtJ + mu * np.eye(X.size), g)
            e2 = errors(X + dX)
            p2 = float(np.mean(e2**2))
            if p2 < perf:
                X, e, perf = X + dX, e2, p2
                mu *= mu_dec
                break
            mu *= mu_inc
        rec["X"].append(X.copy())
    rec["perf"].append(perf)
    rec["mu"].append(mu)
    return rec
