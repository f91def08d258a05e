# `dkpos evaluate` (dkpos.pipeline.evaluate.EvaluationConfig): many random simulated scenes, closed loop.
count: 256          # scenes
seed: 0             # scene i is sample_scenes(1, seed=seed * 1000003 + i)
batch_size: 8       # scenes per closed-loop batch
devices: 1          # processes (CPU, DDP over gloo) or GPUs; results do not depend on it
accelerator: cpu
sensor_seed: 12345  # batch k's sensor noise is seeded by sensor_seed + its first scene index
# pipeline: any key of configs/pipeline.yaml, nested here, e.g.
# pipeline:
#   control:
#     gain: 0.4
