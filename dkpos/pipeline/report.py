"""Reports of a positioning run: the per-frame table (the paper's Table 3), a summary, files.

Millimetres in everything a person reads (the paper's unit), metres inside.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

from torch import Tensor

from dkpos.pipeline.positioning import Status
from dkpos.types import TARGET_CLASSES

__all__ = ["frame_table", "summary", "format_table", "format_summary", "write_table", "write_summary"]


def _mm(x: Tensor) -> list[float | None]:
    return [None if not math.isfinite(v) else round(v * 1000.0, 2) for v in x.tolist()]


def frame_table(result, index: int = 0) -> list[dict]:
    """Rows of the per-frame table of one sequence of a :class:`~dkpos.pipeline.loop.LoopResult`.

    Columns: frame; the pipeline's EEC estimate (x, y, z mm, base frame) and
    whether the end-effector was observed that frame; the true EEC; the
    estimated and the true EEC - TC error.
    """
    out = result.output
    rows = []
    T = out.eec_base.shape[1]
    for t in range(T):
        est = _mm(out.eec_base[index, t])
        true = _mm(result.true_eec_base[index, t])
        err = _mm(out.error_base[index, t])
        terr = _mm(result.true_error[index, t])
        rows.append(
            {
                "frame": t,
                "observed": bool(out.eec_observed[index, t]),
                "eec_x_mm": est[0],
                "eec_y_mm": est[1],
                "eec_z_mm": est[2],
                "true_eec_x_mm": true[0],
                "true_eec_y_mm": true[1],
                "true_eec_z_mm": true[2],
                "err_x_mm": err[0],
                "err_y_mm": err[1],
                "err_z_mm": err[2],
                "true_err_x_mm": terr[0],
                "true_err_y_mm": terr[1],
                "true_err_z_mm": terr[2],
            }
        )
    return rows


def summary(result, permissible_mm, index: int = 0, extra: dict | None = None) -> dict:
    """The outcome of one sequence as a JSON-ready dict."""
    out = result.output
    label = int(out.target_label[index])
    true_cls = int(result.true_class[index]) if result.true_class is not None else None
    d = {
        "status": Status(int(out.status[index])).name.lower(),
        "success": bool(result.success[index]),
        "frames": int(result.q.shape[1]),
        "positioned_frame": int(out.positioned_frame[index]),
        "permissible_mm": list(permissible_mm),
        "final_true_error_mm": _mm(result.final_true_error[index]),
        "final_estimated_error_mm": _mm(result.final_estimated_error[index]),
        "target": {
            "class": TARGET_CLASSES[label] if 0 <= label < len(TARGET_CLASSES) else None,
            "true_class": TARGET_CLASSES[true_cls] if true_cls is not None else None,
            "score": float(out.target_score[index]),
            "tc_px": [round(v, 1) for v in out.tc_px[index].tolist()],
            "true_tc_px": [round(v, 1) for v in result.true_tc_px[index].tolist()],
            "tc_base_mm": _mm(out.tc_base[index]),
            "true_tc_base_mm": _mm(result.true_tc_base[index]),
        },
        "final_eec_base_mm": _mm(result.true_eec_base[index, -1]),
    }
    if extra:
        d.update(extra)
    return d


def format_table(rows: list[dict], every: int = 1) -> str:
    """The per-frame table as fixed-width text (every ``every``-th frame plus the last)."""
    cols = ("EEC x", "EEC y", "EEC z", "true x", "true y", "true z")
    head = f"{'frame':>5} {'seen':>4} | " + " ".join(f"{c:>8}" for c in cols[:3]) + " | "
    head += " ".join(f"{c:>8}" for c in cols[3:]) + " (mm)"
    lines = [head, "-" * len(head)]

    def f(v):
        return f"{v:8.1f}" if v is not None else f"{'-':>8}"

    for i, r in enumerate(rows):
        if i % every and i != len(rows) - 1:
            continue
        lines.append(
            f"{r['frame']:5d} {('yes' if r['observed'] else ''):>4} | {f(r['eec_x_mm'])} {f(r['eec_y_mm'])} "
            f"{f(r['eec_z_mm'])} | {f(r['true_eec_x_mm'])} {f(r['true_eec_y_mm'])} {f(r['true_eec_z_mm'])}"
        )
    return "\n".join(lines)


def format_summary(s: dict) -> str:
    """A few lines a person reads at the end of ``dkpos run``."""
    perm = s["permissible_mm"]
    te = s["final_true_error_mm"]
    ee = s["final_estimated_error_mm"]

    def vec(v):
        return "(" + ", ".join("-" if x is None else f"{x:+.1f}" for x in v) + ")"

    t = s["target"]
    lines = [
        f"target: {t['class']} (true {t['true_class']}, score {t['score']:.3f}); TC pixel {t['tc_px']} "
        f"(true {t['true_tc_px']})",
        f"TC base frame: {vec(t['tc_base_mm'])} mm (true {vec(t['true_tc_base_mm'])})",
        f"status: {s['status']} after {s['frames']} frames",
        f"final error EEC - TC, true:      {vec(te)} mm",
        f"final error EEC - TC, estimated: {vec(ee)} mm",
        f"permissible:                     ({perm[0]:.0f}, {perm[1]:.0f}, {perm[2]:.0f}) mm  -> "
        + ("within" if s["success"] else "NOT within"),
    ]
    return "\n".join(lines)


def write_table(rows: list[dict], path: str | Path) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)


def write_summary(s: dict, path: str | Path) -> None:
    Path(path).write_text(json.dumps(s, indent=2))
