"""dkpos.pipeline: the positioning chain (paper, Figure 1) as stage modules, and what runs it.

- :class:`PositioningPipeline`: the stages composed; hard mode (inference, frame by frame through a
  :class:`PositioningSession`) and soft mode (:meth:`PositioningPipeline.set_soft`, differentiable);
- :class:`PipelineConfig`: the run's settings (``configs/pipeline.yaml``); :class:`PipelineOutput`,
  :class:`Status`;
- the stages: :class:`MotionStage`, :class:`EndEffectorStage`, :class:`TargetStage`;
- :func:`run_closed_loop` (with the simulator), :func:`control_step`, :class:`ControlConfig`;
- :func:`evaluate_scenes` (many random scenes);
- :class:`EndToEndPositioning`, :class:`EndToEndConfig`: the end-to-end training objective.

Names load on first use, so ``import dkpos.pipeline`` stays cheap.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "PositioningPipeline": "dkpos.pipeline.positioning",
    "PositioningSession": "dkpos.pipeline.positioning",
    "PipelineOutput": "dkpos.pipeline.positioning",
    "Status": "dkpos.pipeline.positioning",
    "PipelineConfig": "dkpos.pipeline.config",
    "EndEffectorConfig": "dkpos.pipeline.config",
    "TargetConfig": "dkpos.pipeline.config",
    "MotionStage": "dkpos.pipeline.end_effector",
    "EndEffectorStage": "dkpos.pipeline.end_effector",
    "EndEffectorObservation": "dkpos.pipeline.end_effector",
    "TargetStage": "dkpos.pipeline.target",
    "TargetEstimate": "dkpos.pipeline.target",
    "SoftOutput": "dkpos.pipeline.soft",
    "run_soft": "dkpos.pipeline.soft",
    "run_closed_loop": "dkpos.pipeline.loop",
    "control_step": "dkpos.pipeline.control",
    "ControlConfig": "dkpos.pipeline.control",
    "evaluate_scenes": "dkpos.pipeline.evaluate",
    "EndToEndPositioning": "dkpos.pipeline.end_to_end",
    "EndToEndConfig": "dkpos.pipeline.end_to_end",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'dkpos.pipeline' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
