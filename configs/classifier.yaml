# The shape classifier and its training (dkpos.recognition.config.ClassifierTrainConfig).
# Paper: section "Neural network recognition" and "Target recognition experiment".

net:
  sizes: [7, 20, 3, 3]                       # paper: 7 inputs, 20 (first hidden), 3 (second hidden), 3 outputs
  transfer: [logsig, purelin, purelin]       # paper: logarithmic sigmoid, "purelin", linear output
  init: nguyen-widrow                        # MATLAB newff's initnw; "torch" for PyTorch's default
  coding: paper                              # paper: output values 0.1 (cylinder), 0.2 (square), 1 (sphere); or onehot
                                             #   (traingdx: paper 91.8% held out, seeds 0-9; onehot 99.2%, seeds 0-4; --seeds)
  class_values: [0.1, 0.2, 1.0]              # paper: "The normalized values of the output are 0.1, 0.2 and 1"
  min_score: 0.5                             # ours: score needed to count a sample as recognised

optim:                                       # MATLAB traingdx
  lr: 0.01                                   # paper: initial learning rate 0.01
  lr_inc: 1.05                               # paper: increase ratio 1.05
  lr_dec: 0.7                                # paper: decrease ratio 0.7
  momentum: 0.8                              # paper: momentum constant 0.8
  max_perf_inc: 1.04                         # MATLAB default (not in the paper)
  goal: 1.0e-7                               # paper: training stops at MSE 10^-7
  epochs: 10000                              # paper: at most 10,000 iterations
  min_grad: 1.0e-5                           # MATLAB default (not in the paper)
  max_fail: 6                                # MATLAB default; only with a validation set (the paper has none)
  method: traingdx                           # the paper's; trainlm = Levenberg-Marquardt (MATLAB newff's default)
  lm_mu: 1.0e-3                              # MATLAB trainlm defaults (mu, its decrease / increase ratios, cap)
  lm_mu_dec: 0.1
  lm_mu_inc: 10.0
  lm_mu_max: 1.0e+10
  lm_epochs: 1000                            # MATLAB trainlm default
  lm_min_grad: 1.0e-7                        # MATLAB trainlm default

data:
  seed: 0                                    # ours: seed of the simulated 1000-sample set (600/200/200)
  kinds_per_class: null                      # paper: 30 cylinders, 10 boxes, 10 spheres (null: the simulator's)
  views: null                                # paper: 20 viewing angles per object (null: the simulator's)
  test_fraction: 0.1                         # paper: 900 train (540/180/180), 100 test (60/20/20)
  val_fraction: 0.0                          # paper: no validation set
  split_seed: 0                              # ours: seed of the stratified split
  cache_dir: null                            # ours: feature cache ($DKPOS_CACHE or ~/.cache/dkpos)
  use_cache: true                            # ours: reuse features while the simulator and vision code are unchanged
  robustness_seed: 1                         # ours: fresh scenes for the robustness check (null: skip)
  robustness_segmented: true                 # ours: also on masks segmented from the fresh RGB (vision TargetSegmenter)
  source: protocol                           # ours: protocol (paper's 1000 samples) | pipeline (the pipeline's masks; --ship)
  pipeline_seeds: [1000, 1001]               # ours: sample_scenes seeds of the pipeline-view training scenes
  pipeline_scenes: 1000                      # ours: scenes per seed
  pipeline_eval_seed: 0                      # ours: held-out check on the scenes of `dkpos evaluate` seed 0 (null: skip)
  pipeline_eval_scenes: 256                  # ours: how many of them

rgbd:                                        # ours: the default recognizer (train-classifier --rgbd): RGB-D features
  sizes: [21, 32, 16, 3]                     # 21 RGB-D features (dkpos.recognition.features3d), 32 and 16 hidden, 3 classes
  transfer: [tansig, tansig, purelin]        # two tansig hidden layers, a linear output per class (one-hot coding)
  method: adam                               # adam (full batch, MSE, cosine-annealed lr) or traingdx (optim.* above);
                                             #   realistic sensor, seeds 0-4 adam: 98.92% held out (min 98.75%), 98.19% fresh
                                             #   (min 97.95%; cylinders 97.7%, boxes 97.5%, spheres 99.4%); clean sensor: 99.67%, 99.51%
  lr: 0.01                                   # Adam's initial learning rate
  lr_final: 2.0e-4                           # Adam's learning rate at the last epoch
  epochs: 3000                               # Adam epochs (traingdx: optim.epochs)
  train_seed: 2000                           # sample_rgbd_views seed of the training views
  train_views: 8000                          # training views (about 1/3 per class)
  test_fraction: 0.1                         # held out of the training views
  fresh_seed: 3000                           # fresh objects from another seed (null: skip)
  fresh_views: 2000                          # how many
  render_batch: 32                           # views rendered together (windows of similar size)

seed: 0                                      # ours: seed of the initial weights (the shipped model's)
dtype: float64                               # MATLAB computes in double
engine: lightning                            # ours: Lightning Trainer, or "plain" (the same numbers, less overhead)
steps_per_epoch: 100                         # ours: traingdx epochs per Lightning epoch
log_every: 10                                # ours: log metrics every 10 traingdx epochs
num_threads: 1                               # ours: CPU threads while training (tiny net: one is fastest)
out_dir: runs/classifier                     # ours: checkpoint, figures, logs, report.json
figures: true                                # write Figures 10 and 11
progress: true                               # progress bar
