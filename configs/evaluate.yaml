# `dkpos evaluate` (dkpos.pipeline.evaluate.EvaluationConfig): many random simulated scenes, closed loop.
# `dkpos evaluate --print-config` prints the resolved settings; every run writes them to config.yaml.
count: 256          # scenes
seed: 0             # scene i is sample_scenes(1, seed=seed * 1000003 + i)
batch_size: 8       # scenes per closed-loop batch
devices: 1          # processes (CPU, DDP over gloo) or GPUs; results do not depend on it
accelerator: cpu
sensor_seed: 12345  # batch k's sensor noise is seeded by sensor_seed + its first scene index
# pipeline: any key of configs/pipeline.yaml, nested here (keys left out keep its values), e.g.
#   pipeline:
#     control:
#       gain: 0.4
pipeline:
  tracking:
    # Ours: a constant-velocity state. `dkpos evaluate` has always run this filter (the figures in README.md
    # are its), while `dkpos run` runs the paper's position state (configs/pipeline.yaml). Delete these lines
    # to evaluate the paper's filter.
    motion_model: position_velocity
