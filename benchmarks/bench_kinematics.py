"""Kinematics: dkpos.kinematics against pytorch-kinematics on the same arm and the same work.

Rows (the paper's 5-DOF arm, ``dkpos.kinematics.paper_arm``; the pk chain is built from it by
``to_pytorch_kinematics``, so both compute the same transforms):

- FK at batch 1, 1e3, 1e5: ``DHChain.forward_kinematics(q)`` vs
  ``pk.SerialChain.forward_kinematics(q).get_matrix()``, configurations per second, float32
  (pk's default) and float64. Issue target: >= 10x at batch 1e5.
- Jacobian at batch 1e5: ``DHChain.jacobian`` vs ``pk.SerialChain.jacobian``.
- IK on the same random reachable targets (FK of random joints within the limits):
  * closed form ``paper_arm_ik`` (position + pitch + roll, all 4 branches) vs pk
    ``PseudoInverseIK`` on the same poses (10 retries, 50 iterations, tolerance 1e-6 m / 1e-6 rad);
    issue target: >= 1000x;
  * ``paper_arm_ik_position`` (position only) and ``dls_ik`` (position, and pose) vs pk
    ``PseudoInverseIK`` position-only (orientation weight 0, rotation tolerance > pi);
  solves per second and success rates on 1000 targets (pk's time grows linearly with the number of
  targets, ours is mostly fixed overhead below ~1e4, so fewer targets understate the ratio); a solve
  succeeds when the returned joints are within the
  limits and FK of them is within 1e-6 m, and 1e-6 rad for poses, of the target -- checked by our
  FK for every solver, the same way).

Times are the best of ``--repeat`` runs (the machine is shared: best-of is the least noisy); on a
loaded machine ``--threads 1 --cpu-time`` compares single-thread CPU time instead of wall time.
Run: ``python benchmarks/bench_kinematics.py [--quick] [--repeat R] [--ik-targets N] [--threads T] [--cpu-time]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from dkpos.kinematics import dls_ik, paper_arm, paper_arm_ik, paper_arm_ik_position, to_pytorch_kinematics  # noqa: E402

CLOCK = time.perf_counter


def best_time(fn, repeat: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t = CLOCK()
        fn()
        times.append(CLOCK() - t)
    return min(times)


def row(name: str, ours: float | None, peer: float | None, unit: str, note: str = "") -> None:
    o = f"{ours:12.4g}" if ours is not None else f"{'-':>12}"
    p = f"{peer:12.4g}" if peer is not None else f"{'-':>12}"
    r = f"{ours / peer:9.1f}x" if ours and peer else f"{'-':>10}"
    print(f"{name:<44} {o} {p} {r}  {unit:<10} {note}", flush=True)


def pose_errors(chain, q: torch.Tensor, T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    Tq = chain.forward_kinematics(q.to(T.dtype))
    pe = (Tq[:, :3, 3] - T[:, :3, 3]).norm(dim=-1)
    dR = Tq[:, :3, :3].transpose(-1, -2) @ T[:, :3, :3]
    re = torch.acos(((dR.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1))
    return pe, re


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes, fewer repeats")
    ap.add_argument("--repeat", type=int, default=None)
    ap.add_argument("--ik-targets", type=int, default=None, help="targets for the IK rows (pk is slow)")
    ap.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    ap.add_argument(
        "--cpu-time", action="store_true", help="time process CPU time (fairer on a loaded machine; with --threads 1)"
    )
    args = ap.parse_args(argv)
    if args.cpu_time:
        global CLOCK
        CLOCK = time.process_time
    if args.threads:
        torch.set_num_threads(args.threads)
    repeat = args.repeat or (3 if args.quick else 7)
    n_ik = args.ik_targets or (100 if args.quick else 1000)
    import pytorch_kinematics as pk

    chain = paper_arm()
    g = torch.Generator().manual_seed(0)
    from importlib.metadata import version

    pk_version = version("pytorch-kinematics")
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, pytorch-kinematics {pk_version}")
    print(f"{'work':<44} {'ours':>12} {'peer (pk)':>12} {'ratio':>10}  unit")

    # ---------------------------------------------------------------- FK
    for dtype in (torch.float32, torch.float64):
        pk_chain = to_pytorch_kinematics(chain, dtype=dtype)
        for B in (1, 1000, 10_000 if args.quick else 100_000):
            q = chain.random_configurations(B, g).to(dtype)
            with torch.no_grad():
                t_ours = best_time(lambda q=q: chain.forward_kinematics(q), repeat)
                t_pk = best_time(lambda q=q, c=pk_chain: c.forward_kinematics(q).get_matrix(), repeat)
                err = (chain.forward_kinematics(q) - pk_chain.forward_kinematics(q).get_matrix()).abs().max()
            name = f"FK {str(dtype).removeprefix('torch.')} batch {B}"
            row(name, B / t_ours, B / t_pk, "configs/s", f"max |diff| {float(err):.1e}")
    B = 10_000 if args.quick else 100_000
    q = chain.random_configurations(B, g)
    pk64 = to_pytorch_kinematics(chain, dtype=torch.float64)
    with torch.no_grad():
        t_ours = best_time(lambda: chain.jacobian(q), repeat)
        t_pk = best_time(lambda: pk64.jacobian(q), repeat)
    row(f"Jacobian float64 batch {B}", B / t_ours, B / t_pk, "configs/s")

    # ---------------------------------------------------------------- IK targets
    q_true = chain.random_configurations(n_ik, g)
    T = chain.forward_kinematics(q_true)
    p = T[:, :3, 3]
    psi = torch.atan2(p[:, 1], p[:, 0])
    a = T[:, :3, 2]
    pitch = torch.atan2(a[:, 2], a[:, 0] * torch.cos(psi) + a[:, 1] * torch.sin(psi))
    front = (torch.remainder(q_true[:, 0] - psi + math.pi, 2 * math.pi) - math.pi).abs() < 1e-6
    roll = torch.where(front, q_true[:, 4], q_true[:, 4] - math.pi)
    tol = 1e-6

    def success(q_sol: torch.Tensor, pose: bool) -> float:
        pe, re = pose_errors(chain, q_sol, T)
        ok = (pe <= tol) & chain.within_limits(q_sol.to(T.dtype))
        if pose:
            ok &= re <= tol
        return float(ok.double().mean())

    # pk: the same poses, its PseudoInverseIK
    limits = chain.qlim.to(torch.float64)
    pk_pose = pk.PseudoInverseIK(
        pk64,
        max_iterations=50,
        num_retries=10,
        joint_limits=limits,
        pos_tolerance=tol,
        rot_tolerance=tol,
        early_stopping_any_converged=True,
    )
    pk_pos = pk.PseudoInverseIK(
        pk64,
        max_iterations=50,
        num_retries=10,
        joint_limits=limits,
        pos_tolerance=tol,
        rot_tolerance=4.0,
        orientation_weight=0.0,
        early_stopping_any_converged=True,
    )
    target_tf = pk.Transform3d(matrix=T, dtype=torch.float64)

    def pk_solve(ik):
        sol = ik.solve(target_tf)
        pe = sol.err_pos.clone()
        pe[~sol.converged] = float("inf")
        k = pe.argmin(dim=1)
        return sol.solutions[torch.arange(n_ik), k]

    pk_reps = 1 if args.quick else 2
    t_pk_pose = best_time(lambda: pk_solve(pk_pose), pk_reps)
    q_pk_pose = pk_solve(pk_pose)
    t_pk_pos = best_time(lambda: pk_solve(pk_pos), pk_reps)
    q_pk_pos = pk_solve(pk_pos)

    # ours: closed form, all branches; a solve succeeds if a valid branch reproduces the pose
    def closed_form():
        return paper_arm_ik(p, pitch, roll)

    t_cf = best_time(closed_form, repeat)
    sol = closed_form()
    k = sol.valid.to(torch.int8).argmax(dim=1)
    q_cf = sol.q[torch.arange(n_ik), k]
    s_cf = success(q_cf, True) if bool(sol.valid.any(dim=1).all()) else success(q_cf, True) * 0.0
    note = f"success ours {s_cf:.1%} (4 branches each), pk {success(q_pk_pose, True):.1%}"
    row(f"IK pose, closed form vs pk PseudoInverseIK ({n_ik})", n_ik / t_cf, n_ik / t_pk_pose, "solves/s", note)

    t_dls = best_time(lambda: dls_ik(chain, T, generator=torch.Generator().manual_seed(1)), 1)
    q_dls = dls_ik(chain, T, generator=torch.Generator().manual_seed(1)).q
    note = f"success ours {success(q_dls, True):.1%}, pk {success(q_pk_pose, True):.1%}"
    row(f"IK pose, DLS vs pk PseudoInverseIK ({n_ik})", n_ik / t_dls, n_ik / t_pk_pose, "solves/s", note)

    t_cfp = best_time(lambda: paper_arm_ik_position(p), repeat)
    q_cfp = paper_arm_ik_position(p).q
    note = f"success ours {success(q_cfp, False):.1%}, pk {success(q_pk_pos, False):.1%}"
    row(f"IK position, closed form vs pk ({n_ik})", n_ik / t_cfp, n_ik / t_pk_pos, "solves/s", note)

    t_dlsp = best_time(lambda: dls_ik(chain, p, generator=torch.Generator().manual_seed(1)), 1)
    q_dlsp = dls_ik(chain, p, generator=torch.Generator().manual_seed(1)).q
    note = f"success ours {success(q_dlsp, False):.1%}, pk {success(q_pk_pos, False):.1%}"
    row(f"IK position, DLS vs pk ({n_ik})", n_ik / t_dlsp, n_ik / t_pk_pos, "solves/s", note)

    # closed form at scale; pk would take minutes on these, so its column repeats its rate on the
    # targets above (pk's solves/s is flat in the number of targets: 340-370/s at 300, 1000 and 3000)
    B = 10_000 if args.quick else 100_000
    qb = chain.random_configurations(B, g)
    Tb = chain.forward_kinematics(qb)
    pb = Tb[:, :3, 3]
    zb = Tb[:, :3, 2]
    psib = torch.atan2(pb[:, 1], pb[:, 0])
    pitchb = torch.atan2(zb[:, 2], zb[:, 0] * torch.cos(psib) + zb[:, 1] * torch.sin(psib))
    t_big = best_time(lambda: paper_arm_ik(pb, pitchb, 0.0), repeat)
    note = f"pk column: its rate on the {n_ik} targets above"
    row(f"IK pose closed form, batch {B} (4 branches)", B / t_big, n_ik / t_pk_pose, "solves/s", note)
    t_big = best_time(lambda: paper_arm_ik_position(pb), max(1, repeat // 2))
    row(f"IK position-only closed form, batch {B}", B / t_big, n_ik / t_pk_pos, "solves/s", note)
    t_one = best_time(lambda: paper_arm_ik_position(Tb[:1, :3, 3], q_ref=qb[:1]), repeat * 5)
    row("IK position-only closed form, batch 1 (closed loop)", 1 / t_one, None, "solves/s", f"{t_one * 1e3:.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
