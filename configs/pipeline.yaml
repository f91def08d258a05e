# The positioning pipeline (dkpos.pipeline.PipelineConfig). Any key of the dataclasses can be set here or
# on the command line (`dkpos run control.gain=0.4`); keys left out keep their defaults, which are the
# paper's values where it gives one.
vision:
  motion:
    threshold: 0.0118        # paper, "End-effector state estimation": binary threshold T = 0.0118 (gray in [0,1])
    median_ksize: 3          # paper: median filtering (window not stated)
    morph_ksize: 3           # paper: erosion and dilation "to remove holes" (element not stated)
    morphology: [open, close]
  segment:                   # paper, "Image preprocessing": gray -> median -> morphology -> Canny fusion -> threshold
    threshold: fixed         # the method is not stated; the simulator's targets are dark, so a fixed level works
    fixed_threshold: 68.0    # 8-bit gray between the darkest background (~75) and the targets (< 70)
    invert: true             # the target is the dark side
    fusion_alpha: 1.0        # weighted fusion of the image and its Canny edges (weights not stated)
    fusion_beta: 1.0
    canny_low: 50.0
    canny_high: 150.0
end_effector:
  observation: motion_color  # motion-gated colour marker; "motion" = the paper's plain moving-blob centroid
  hue_deg: 25.0              # the gripper marker (orange in the simulator)
  radius_m: 0.03             # gripper sphere radius, for the known-radius fit
target:
  depth_frames: 5            # static target: median depth of the first frames
  sor_k: 25                  # paper, "Point cloud processing": m = 25 neighbours
  sor_std_mul: 4.0           # paper: n = 4 standard deviations
  simplify_cell_m: 0.01      # paper, "TPC data compression": cube side L (value not stated)
  simplify_keep_ratio: 0.5   # paper: rate xi (value not stated)
  centroid: class_aware      # fit a primitive (the camera sees only the front surface)
  primitive: residual        # the primitive whose fit explains the cloud best ("label": the classifier's)
  label_margin: 1.5          # the classifier's class wins unless another fits 1.5x better
  support_plane: true        # the table plane found around the target is its bottom
tracking:
  num_particles: 100         # paper: M = 100
  process_noise_var: 10.0    # paper: process noise covariance 10 (px^2)
  measurement_noise_var: 1.0 # paper: measurement noise covariance 1 (px^2)
  motion_model: position     # paper: the state is the EEC position (position_velocity is available)
control:
  gain: 0.5                  # fraction of the remaining error commanded per frame (ours)
  max_step_m: 0.02           # largest commanded EE step per frame (ours)
  max_frames: 150            # closed-loop frame budget (the paper's video has 73 frames)
  tolerance_fraction: 0.5    # stop once the estimated error is within half the permissible one
permissible_mm: [20.0, 25.0, 20.0]   # paper, "Positioning experiment": 20, 25, 20 mm along x, y, z
classifier: null             # a checkpoint; null = the model shipped with dkpos
seed: 0
