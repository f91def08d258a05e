"""Probes of the positioning pipeline's API and of ``dkpos run``/``evaluate`` options (probe sections 1 and 3)."""

from __future__ import annotations

import functools
import math
import tempfile
from pathlib import Path

import torch

from tests.reliability._probe import register, run_cli
from tests.reliability._recordings import small_recording, small_sequence


@functools.cache
def _pipeline():
    from dkpos.pipeline.positioning import PositioningPipeline

    return PositioningPipeline()


def _seq(**change):
    from dkpos.types import RGBDSequence

    s = small_sequence()
    fields = {"rgb": s.rgb, "raw_depth": s.raw_depth, "camera": s.camera, "ground_truth": dict(s.ground_truth)}
    fields.update(change)
    return RGBDSequence(**fields)


def _session(**change):
    s = small_sequence()
    return _pipeline().start(1, change.get("camera", s.camera), s.ground_truth["T_base_cam"])


@register("pipeline", "T_base_cam NaN for one sequence", names="T_base_cam")
def _():
    T = small_sequence().ground_truth["T_base_cam"].clone()
    T[0, 1, 3] = math.nan
    return _pipeline()(_seq(), T_base_cam=T)


@register("pipeline", "T_base_cam not rigid (scaled rotation)", names="T_base_cam")
def _():
    T = small_sequence().ground_truth["T_base_cam"].clone()
    T[0, :3, :3] *= 2
    return _pipeline()(_seq(), T_base_cam=T)


@register("pipeline", "camera 640x480 on 160x120 frames", names=("rgb", "camera"))
def _():
    from dkpos.geometry.camera import KinectV1

    s = small_sequence()
    return _pipeline()(_seq(camera=KinectV1()), T_base_cam=s.ground_truth["T_base_cam"])


@register("pipeline", "float rgb in 0..255 instead of [0,1]", names="rgb")
def _():
    return _pipeline()(_seq(rgb=small_sequence().rgb.float()))


@register("pipeline", "float rgb with a NaN pixel", names="rgb")
def _():
    rgb = small_sequence().rgb.float() / 255
    rgb[0, 2, 1, 5, 5] = math.nan
    return _pipeline()(_seq(rgb=rgb))


@register("pipeline", "session: raw depth -7", names="raw_depth")
def _():
    s = small_sequence()
    raw = s.raw_depth[:, 0].clone()
    raw[0, 0, 3, 3] = -7
    return _session().observe(s.rgb[:, 0], raw)


@register("pipeline", "session: raw depth 1e9", names="raw_depth")
def _():
    s = small_sequence()
    raw = s.raw_depth[:, 0].clone()
    raw[0, 0, 3, 3] = 10**9
    return _session().observe(s.rgb[:, 0], raw)


@register("pipeline", "session: raw readings passed as float (read as metres, far out of range)", names="raw_depth")
def _():
    s = small_sequence()
    return _session().observe(s.rgb[:, 0], s.raw_depth[:, 0].float())


@register("pipeline", "session: rgb int32", names="rgb")
def _():
    s = small_sequence()
    return _session().observe(s.rgb[:, 0].to(torch.int32), s.raw_depth[:, 0])


@register("pipeline", "session: NaN joints", names="q")
def _():
    s = small_sequence()
    q = s.ground_truth["q"][:, 0].clone()
    q[0, 1] = math.nan
    return _session().observe(s.rgb[:, 0], s.raw_depth[:, 0], q)


@register("pipeline", "session: follows of the wrong shape", names="follows")
def _():
    s = small_sequence()
    return _session().observe(s.rgb[:, 0], s.raw_depth[:, 0], follows=torch.ones(3, dtype=torch.bool))


@register(
    "pipeline",
    "empty batch B = 0",
    ok=lambda out: out.status.shape == (0,) and out.eec_base.shape == (0, 8, 3),
)
def _():
    s = small_sequence()
    empty = _seq(rgb=s.rgb[:0], raw_depth=s.raw_depth[:0], ground_truth={})
    return _pipeline()(empty, T_base_cam=torch.eye(4)[None][:0])


@register("pipeline", "q with T = 5 for a sequence of 8 frames", names="q")
def _():
    return _pipeline()(_seq(), q=small_sequence().ground_truth["q"][:, :5])


@register("pipeline", "q with 4 joints for a 5-joint arm", names="q")
def _():
    return _pipeline()(_seq(), q=small_sequence().ground_truth["q"][..., :4])


@register("pipeline", "one all-black sequence beside a good one", ok=lambda out: out.status.shape == (2,))
def _():
    from dkpos.pipeline.positioning import Status

    s = small_sequence()
    rgb = torch.cat([s.rgb, torch.zeros_like(s.rgb)])
    raw = torch.cat([s.raw_depth, torch.full_like(s.raw_depth, 2047)])
    gt = {"T_base_cam": s.ground_truth["T_base_cam"].expand(2, 4, 4)}
    out = _pipeline()(_seq(rgb=rgb, raw_depth=raw, ground_truth=gt))
    assert int(out.status[1]) == Status.TARGET_NOT_FOUND
    return out


# ---------------------------------------------------------------------------------------------- the stages


def _stage_frames():
    """The small sequence's frame 1 as the stages take it: rgb, metric depth, an all-moving mask, the camera."""
    from dkpos.geometry.camera import raw_to_depth

    s = small_sequence()
    depth = raw_to_depth(s.raw_depth[:, 1].clamp(0, 2047), s.camera).to(torch.float32)
    motion = torch.ones_like(depth, dtype=torch.bool)
    return s.rgb[:, 1], depth, motion, s.camera


@register("pipeline", "end effector: metric depth passed with a raw-depth table", names="depth")
def _():
    from dkpos.geometry.camera import raw_to_depth

    rgb, depth, motion, cam = _stage_frames()
    lut = raw_to_depth(torch.arange(2048), cam).to(torch.float32)
    return _pipeline().end_effector(motion, rgb, depth, cam, depth_lut=lut)


@register("pipeline", "end effector: soft mode with the plain motion observation", names="observation")
def _():
    from dkpos.pipeline.config import EndEffectorConfig
    from dkpos.pipeline.end_effector import EndEffectorStage

    rgb, depth, motion, cam = _stage_frames()
    stage = EndEffectorStage(EndEffectorConfig(observation="motion"))
    stage.soft = True
    return stage(motion.float(), rgb, depth, cam)


@register(
    "pipeline",
    "end effector: no marker in view",
    ok=lambda obs: obs.valid.tolist() == [False] and not bool(obs.blob.any()),
)
def _():
    rgb, depth, motion, cam = _stage_frames()
    return _pipeline().end_effector(motion, torch.full_like(rgb, 128), depth, cam)


@register("pipeline", "target stage: depth of another image size", names="depth")
def _():
    rgb, depth, _, cam = _stage_frames()
    return _pipeline().target(rgb, depth[..., :-1], cam)


@register("pipeline", "target stage: grey frames instead of RGB", names="rgb")
def _():
    rgb, depth, _, cam = _stage_frames()
    return _pipeline().target(rgb[:, :1], depth, cam)


@register(
    "pipeline",
    "target stage: an all-white frame",
    ok=lambda est: est.ok.tolist() == [False] and est.found.tolist() == [False],
)
def _():
    rgb, depth, _, cam = _stage_frames()
    return _pipeline().target(torch.full_like(rgb, 255), depth, cam)


@functools.cache
def _soft_pipeline():
    """A pipeline of its own in soft mode (the end-to-end objective switches it; the shared one stays hard)."""
    import copy

    from dkpos.pipeline.end_to_end import EndToEndConfig, EndToEndPositioning
    from dkpos.pipeline.positioning import PositioningPipeline

    p = PositioningPipeline(classifier=copy.deepcopy(_pipeline().classifier))
    EndToEndPositioning(p, EndToEndConfig(num_particles=8))
    return p


@register("pipeline", "soft mode: a sequence without a camera pose", names="T_base_cam")
def _():
    return _soft_pipeline()(_seq(ground_truth={}))


@register("pipeline", "soft mode: a 2-frame sequence", names="at least 3 frames")
def _():
    s = small_sequence()
    return _soft_pipeline()(
        _seq(rgb=s.rgb[:, :2], raw_depth=s.raw_depth[:, :2], ground_truth={}), T_base_cam=s.ground_truth["T_base_cam"]
    )


@register("pipeline", "end-to-end objective on an Otsu-threshold pipeline", names="fixed")
def _():
    from dataclasses import replace

    from dkpos.pipeline.config import PipelineConfig
    from dkpos.pipeline.end_to_end import EndToEndPositioning
    from dkpos.pipeline.positioning import PositioningPipeline

    cfg = PipelineConfig()
    cfg.vision = replace(cfg.vision, segment=replace(cfg.vision.segment, threshold="otsu"))
    return EndToEndPositioning(PositioningPipeline(cfg, classifier=_pipeline().classifier))


# ---------------------------------------------------------------------------------------------- CLI options


def _rec() -> Path:
    return small_recording(Path(tempfile.mkdtemp(prefix="dkpos-probe-")) / "rec")


@register("cli", "run --scene-seed 5 with --input", ok=lambda r: r.one_line_error and "--scene-seed" in r.err)
def _():
    return run_cli("run", "--input", str(_rec()), "--scene-seed", "5", "--no-figures", "--quiet")


@register("cli", "run --seed 3 with --input", ok=lambda r: r.one_line_error and "--seed" in r.err)
def _():
    return run_cli("run", "--input", str(_rec()), "--seed", "3", "--no-figures", "--quiet")


@register("cli", "run --output an existing file", ok=lambda r: r.one_line_error and "--output" in r.err)
def _():
    f = Path(tempfile.mkdtemp()) / "a_file"
    f.write_text("x")
    return run_cli("run", "--input", str(_rec()), "--output", str(f), "--no-figures", "--quiet")


@register("cli", "run --output that cannot be created", ok=lambda r: r.one_line_error and "--output" in r.err)
def _():
    return run_cli("run", "--output", "/proc/dkpos/x", "--no-figures", "--quiet", "control.max_frames=3")


@register("cli", "run --input, --output that cannot be written", ok=lambda r: r.one_line_error and "--output" in r.err)
def _():
    return run_cli("run", "--input", str(_rec()), "--output", "/proc/self/net", "--no-figures", "--quiet")


@register("cli", "evaluate --output a folder dkpos did not write", ok=lambda r: r.one_line_error and "did not" in r.err)
def _():
    d = Path(tempfile.mkdtemp())
    (d / "notes.txt").write_text("mine")
    return run_cli("evaluate", "--input", str(_rec()), "--output", str(d), "--quiet")


@register("cli", "evaluate --length 2 (below three frames)", ok=lambda r: r.one_line_error and "--length" in r.err)
def _():
    return run_cli("evaluate", "--input", str(_rec()), str(_rec()), "--length", "2", "--quiet")
