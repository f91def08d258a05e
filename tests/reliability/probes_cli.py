"""Probes of the ``dkpos`` command's error handling (section 1 of the reliability probe, rows 1-17, 22-29, 33-35).

A user error (a bad key or value, a bad file named on the command line) is promised as one line on stderr,
``dkpos <cmd>: <message>`` naming what is wrong, and exit status 2, before any work is done: each probe demands
``CliResult.one_line_error`` and the key (or file) in the message. Every value here is refused while the
configuration loads, so no probe runs a pipeline.
"""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path

from tests.reliability._probe import register, run_cli


@functools.cache
def _root() -> Path:
    root = Path(tempfile.mkdtemp(prefix="dkpos-probes-cli-"))
    atexit.register(shutil.rmtree, root, True)
    return root


@functools.cache
def _recording() -> str:
    """A native recording of 4 frames of 16x12 px with a camera pose (synthetic, written once)."""
    import torch

    from dkpos.geometry.camera import KinectV1
    from dkpos.io import write_recording
    from dkpos.types import RGBDSequence

    g = torch.Generator().manual_seed(0)
    B, T, H, W = 1, 4, 12, 16
    rgb = torch.randint(0, 256, (B, T, 3, H, W), generator=g, dtype=torch.uint8)
    raw = torch.randint(400, 1000, (B, T, 1, H, W), generator=g)
    gt = {"T_base_cam": torch.eye(4, dtype=torch.float64)[None], "q": torch.zeros(B, T, 5)}
    seq = RGBDSequence(rgb, raw, KinectV1(width=W, height=H), 30.0, None, gt, {})
    return str(write_recording(seq, _root() / "rec0", format="native"))


def _out(name: str) -> str:
    return str(_root() / "out" / name)


def _run(*args: str):
    """``dkpos run --input rec0 --no-figures --quiet ARGS`` into a fresh output folder."""
    name = "_".join(a.strip("-").replace("/", "_")[:24] for a in args) or "plain"
    return run_cli("run", "--input", _recording(), "--no-figures", "--quiet", "--output", _out(name), *args)


def _rejects(*needles: str):
    """The check on a CLI result: a one-line user error whose message names every one of ``needles``."""

    def ok(result) -> bool:
        return result.one_line_error and all(n in result.err for n in needles)

    return ok


def _file(name: str, text: str) -> str:
    p = _root() / "files" / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return str(p)


# --------------------------------------------------------------------------- rows 1-8: already clear at load


@register("cli", "row 1: unknown command", ok=_rejects("frobnicate"))
def _unknown_command():
    return run_cli("frobnicate")


@register("cli", "row 2: unknown key", ok=_rejects("tracking.num_particlez", "unknown key"))
def _unknown_key():
    return _run("tracking.num_particlez=5")


@register("cli", "row 3: a string for an int", ok=_rejects("tracking.num_particles", "'abc'"))
def _string_for_int():
    return _run("tracking.num_particles=abc")


@register("cli", "row 4: a negative count", ok=_rejects("tracking.num_particles", "-5"))
def _negative_count():
    return _run("tracking.num_particles=-5")


@register("cli", "row 5: a float for an int", ok=_rejects("tracking.num_particles", "2.5"))
def _float_for_int():
    return _run("tracking.num_particles=2.5")


@register("cli", "row 6: a NaN variance", ok=_rejects("tracking.process_noise_var", "nan"))
def _nan_variance():
    return _run("tracking.process_noise_var=.nan")


@register("cli", "row 7: an empty value", ok=_rejects("control.gain"))
def _empty_value():
    return _run("control.gain=")


@register("cli", "row 8: no '='", ok=_rejects("control.gain", "KEY=VALUE"))
def _no_equals():
    return _run("control.gain")


# --------------------------------------------------------------------------- rows 9-17: ranges, refused at load


@register("cli", "row 9: motion threshold 0", ok=_rejects("vision.motion.threshold", "got 0"))
def _threshold_zero():
    return _run("vision.motion.threshold=0")


@register("cli", "row 10: motion threshold NaN", ok=_rejects("vision.motion.threshold", "nan"))
def _threshold_nan():
    return _run("vision.motion.threshold=.nan")


@register("cli", "row 11: motion threshold -1", ok=_rejects("vision.motion.threshold", "-1"))
def _threshold_negative():
    return _run("vision.motion.threshold=-1")


@register("cli", "motion threshold 1.5 (above gray's range)", ok=_rejects("vision.motion.threshold", "1.5"))
def _threshold_above_one():
    return _run("vision.motion.threshold=1.5")


@register("cli", "row 12: sor_k 0", ok=_rejects("target.sor_k", "got 0"))
def _sor_k_zero():
    return _run("target.sor_k=0")


@register("cli", "row 13: sor_k -3", ok=_rejects("target.sor_k", "-3"))
def _sor_k_negative():
    return _run("target.sor_k=-3")


@register("cli", "row 14: even median window", ok=_rejects("vision.motion.median_ksize", "got 4"))
def _median_even():
    return _run("vision.motion.median_ksize=4")


@register("cli", "row 15: median window 0", ok=_rejects("vision.motion.median_ksize", "got 0"))
def _median_zero():
    return _run("vision.motion.median_ksize=0")


@register("cli", "even segmentation median window", ok=_rejects("vision.segment.median_ksize", "got 2"))
def _segment_median_even():
    return _run("vision.segment.median_ksize=2")


@register("cli", "even morphology element", ok=_rejects("vision.motion.morph_ksize", "got 4"))
def _morph_even():
    return _run("vision.motion.morph_ksize=4")


@register("cli", "row 16: NaN permissible errors", ok=_rejects("permissible_mm", "nan"))
def _permissible_nan():
    return _run("permissible_mm=[.nan,.nan,.nan]")


@register("cli", "negative permissible error", ok=_rejects("permissible_mm", "-20"))
def _permissible_negative():
    return _run("permissible_mm=[-20,25,20]")


@register("cli", "row 17: a 2x2 camera pose", ok=_rejects("T_base_cam", "4x4"))
def _pose_2x2():
    return _run("T_base_cam=[[1,0],[0,1]]")


@register("cli", "a scaled camera pose (not rigid)", ok=_rejects("T_base_cam", "rigid"))
def _pose_scaled():
    return _run("T_base_cam=[[2,0,0,0],[0,2,0,0],[0,0,2,0],[0,0,0,1]]")


@register("cli", "a camera pose with a projective last row", ok=_rejects("T_base_cam", "rigid"))
def _pose_projective():
    return _run("T_base_cam=[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,1,1]]")


@register("cli", "Canny low above high", ok=_rejects("vision.segment.canny_low", "vision.segment.canny_high"))
def _canny_order():
    return _run("vision.segment.canny_low=200")


@register("cli", "unknown morphology operation", ok=_rejects("vision.segment.morphology", "'smooth'"))
def _segment_morphology():
    return _run("vision.segment.morphology=[smooth]")


@register("cli", "reader fps 0 (--io-set)", ok=_rejects("fps", "got 0"))
def _io_fps_zero():
    return _run("--io-set", "fps=0")


# --------------------------------------------------------------------------- rows 22-24: closed loop, tracking


@register("cli", "row 22: closed loop, NaN gain", ok=_rejects("control.gain", "nan"))
def _gain_nan():
    return run_cli("run", "--no-figures", "--quiet", "--output", _out("gain_nan"), "control.gain=.nan")


@register("cli", "row 23: closed loop, no frames", ok=_rejects("control.max_frames", "got 0"))
def _max_frames_zero():
    return run_cli("run", "--no-figures", "--quiet", "--output", _out("frames0"), "control.max_frames=0")


@register("cli", "closed loop, gain above 1", ok=_rejects("control.gain", "3"))
def _gain_large():
    return run_cli("run", "--no-figures", "--quiet", "--output", _out("gain3"), "control.gain=3")


@register("cli", "row 24: infinite process noise", ok=_rejects("tracking.process_noise_var", "inf"))
def _noise_inf():
    return _run("tracking.process_noise_var=.inf")


@register("cli", "infinite initial spread", ok=_rejects("tracking.init_position_var", "inf"))
def _init_inf():
    return _run("tracking.init_position_var=.inf")


# --------------------------------------------------------------------------- rows 25-27: YAML


@register("cli", "row 25: python tag in an override", ok=_rejects("seed"))
def _override_python_tag():
    marker = _root() / "row25_marker"
    result = _run(f'seed=!!python/object/apply:os.system ["touch {marker}"]')
    if marker.exists():
        raise RuntimeError("the override ran code")
    return result


@register("cli", "row 26: malformed YAML in an override", ok=_rejects("control.gain"))
def _override_malformed():
    return _run("control.gain=[1")


@register("cli", "row 27: python tag in --config", ok=_rejects("evil.yaml"))
def _config_python_tag():
    marker = _root() / "row27_marker"
    path = _file("evil.yaml", f'seed: !!python/object/apply:os.system ["touch {marker}"]\n')
    result = _run("--config", path)
    if marker.exists():
        raise RuntimeError("the config file ran code")
    return result


@register("cli", "a --config with an out-of-range value", ok=_rejects("range.yaml", "control.gain"))
def _config_range():
    return _run("--config", _file("range.yaml", "control:\n  gain: -1\n"))


# --------------------------------------------------------------------------- rows 28-29: checkpoints


def _checkpoint(name: str, payload) -> str:
    import torch

    p = _root() / "files" / name
    p.parent.mkdir(parents=True, exist_ok=True)
    torch.save(payload, p)
    return str(p)


@register("cli", "row 28: checkpoint without spec", ok=_rejects("nospec.pt", "spec"))
def _checkpoint_nospec():
    path = _checkpoint("nospec.pt", {"format": "dkpos.recognition.Classifier", "version": 1, "state_dict": {}})
    return _run(f"classifier={path}")


class _Reducer:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


@register("cli", "row 29: checkpoint with a pickle payload", ok=_rejects("evil_torch.pt"))
def _checkpoint_pickle():
    marker = _root() / "row29_marker"
    path = _checkpoint("evil_torch.pt", {"format": "dkpos.recognition.Classifier", "x": _Reducer(marker)})
    result = _run(f"classifier={path}")
    if marker.exists():
        raise RuntimeError("the checkpoint ran code")
    return result


@register("cli", "missing checkpoint", ok=_rejects("absent.pt", "does not exist"))
def _checkpoint_missing():
    return _run(f"classifier={_root() / 'absent.pt'}")


# --------------------------------------------------------------------------- rows 33-35: evaluate


def _evaluate(*args: str):
    name = "evaluate_" + "_".join(a.strip("-") for a in args)
    return run_cli("evaluate", "--quiet", "--output", _out(name), *args)


@register("cli", "row 33: evaluate --count 0", ok=_rejects("count", "got 0"))
def _count_zero():
    return _evaluate("--count", "0")


@register("cli", "row 34: evaluate --batch-size -1", ok=_rejects("batch_size", "-1"))
def _batch_negative():
    return _evaluate("--batch-size", "-1")


@register("cli", "row 35: evaluate --devices 0", ok=_rejects("devices", "got 0"))
def _devices_zero():
    return _evaluate("--devices", "0")


@register("cli", "evaluate, unknown accelerator", ok=_rejects("accelerator", "'quantum'"))
def _accelerator():
    return _evaluate("accelerator=quantum")


@register("cli", "evaluate, pipeline key out of range", ok=_rejects("pipeline.tracking.num_particles", "got 0"))
def _evaluate_nested():
    return _evaluate("pipeline.tracking.num_particles=0")


# --------------------------------------------------------------------------- the other commands


@register("cli", "render, image_scale 0", ok=_rejects("image_scale", "got 0"))
def _render_scale():
    return run_cli("render", "--out", _out("render_scale0"), "--no-preview", "--set", "image_scale=0")


@register("cli", "render, NaN fps", ok=_rejects("fps", "nan"))
def _render_fps():
    return run_cli("render", "--out", _out("render_fps"), "--no-preview", "--set", "fps=.nan")


@register("cli", "train-classifier, a layer of 200000 units", ok=_rejects("net.sizes", "200000"))
def _classifier_sizes():
    return run_cli("train-classifier", "--out", _out("clf_sizes"), "--set", "net.sizes=[7, 200000, 3]")


@register("cli", "train-classifier, negative learning rate", ok=_rejects("optim.lr", "-1"))
def _classifier_lr():
    return run_cli("train-classifier", "--out", _out("clf_lr"), "--set", "optim.lr=-1")


@register("cli", "train-end-to-end, two frames per sequence", ok=_rejects("data.num_frames", "got 2"))
def _e2e_frames():
    return run_cli("train-end-to-end", "--output", _out("e2e_frames"), "data.num_frames=2")


@register("cli", "train-end-to-end, no epochs", ok=_rejects("training.max_epochs", "got 0"))
def _e2e_epochs():
    return run_cli("train-end-to-end", "--output", _out("e2e_epochs"), "training.max_epochs=0")
