# End-to-end training and the miscalibration experiment (dkpos.pipeline.e2e_training.ExperimentConfig).
# `dkpos train-end-to-end` / `python train/train_end_to_end.py`; any key can be overridden: training.max_epochs=20.
# None of these values are in the paper (it trains only the classifier); they are ours.
e2e:                               # dkpos.pipeline.end_to_end.EndToEndConfig
  learn_motion_threshold: false    # the colour-gated observation gives T no well-posed gradient (see the docs)
  learn_motion_temperature: true
  learn_target_threshold: true     # the segmentation threshold (pipeline: 68 grey levels)
  learn_target_temperature: true
  learn_camera: true               # T_base_cam @ exp(xi), xi in se(3)
  learn_dh_offsets: false          # joint zero offsets of dh_offset_joints (the arm model is right here)
  dh_offset_joints: [0, 1, 2, 3]
  learn_link_lengths: false
  learn_noise: true                # particle-filter noise variances
  learn_classifier: true           # BP net weights (cross-entropy)
  motion_temperature: 1.0          # grey levels
  target_temperature: 4.0          # grey levels
  selection_temperature: 0.2       # soft largest component ~ area^(1/t), annealed during training
  selection_temperature_start: 0.6 # from this (geometric), so a wrong threshold still sees the target
  class_temperature: 0.01
  resampling: ot                   # differentiable resampling: ot (Corenflos et al.) or soft (Karkus et al.)
  num_particles: 32
  length_scale_m: 0.01             # 1 cm of error = 1 loss unit
  w_eec: 0.5                       # filtered EEC vs truth
  w_observation: 1.0               # gripper-fit EEC vs truth
  w_tc: 1.0
  w_class: 0.1
  w_kinematic: 0.0                 # |FK(q) - EEC_vision|, no ground truth needed
  camera_from_tc: false            # the camera learns from the EEC terms; the TC term trains the target chain
  lr_threshold: 3.0                # grey levels per step (Adam)
  lr_temperature: 0.05
  lr_camera: 0.004                 # rad and m per step
  lr_noise: 0.05
  lr_classifier: 0.001
data:
  downscale: 2                     # 320x240 (intrinsics scaled with it)
  train_scenes: 16
  val_scenes: 8
  train_seed: 1001
  val_seed: 2002
  num_frames: 12
  stride: 5
  batch_size: 4
  sensor_seed: 7
miscalibration:                    # the experiment: camera off by 3 cm and 3 degrees, thresholds off by 50%
  translation_m: 0.03
  rotation_deg: 3.0
  threshold_factor: 1.5
  seed: 3
training:
  max_epochs: 30                   # the validation scenes still improve past 12 epochs (TC 16.7 -> 11.0 mm)
  final_lr_fraction: 0.1
  gradient_clip: 10.0
  seed: 0
eval_scenes: 12                    # held-out scenes (open and closed loop)
eval_seed: 3003
eval_batch: 6
eval_max_frames: 80                # closed-loop frame budget of the evaluation (a calibrated run needs ~25)
pipeline_config: null              # null: configs/pipeline.yaml
