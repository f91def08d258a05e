# The positioning pipeline (dkpos.pipeline.PipelineConfig): every setting of `dkpos run`. Any key can be set
# here or on the command line (`dkpos run control.gain=0.4`); `dkpos run --print-config` prints the result,
# and every run writes it to config.yaml beside its outputs. These values are the dataclasses' defaults, key
# by key (tests/test_config.py). A value marked "paper" is the paper's (the section named; dkpos.paper holds
# each one, named); everything else is ours and says why.

# The Kinect v1 depth camera (dkpos.geometry.KinectV1): `dkpos run` and `dkpos evaluate` render with it and
# the pipeline converts its depth with it. A recording (--input) brings its own camera (configs/io.yaml).
camera:
  # Intrinsics: Burrus's depth-camera calibration (docs: REFERENCE.md), pixels.
  fx: 594.21
  fy: 591.04
  cx: 339.31
  cy: 242.74
  width: 640
  height: 480
  rgb_offset: 0.025          # IR -> RGB camera baseline along x (m), used by register_depth
  depth:                     # raw 11-bit disparity -> metres (dkpos.geometry.DepthModel)
    # paper, "Point cloud acquisition": d = K tan(H d_raw + L) - O
    kind: tan                # tan | inverse
    H: 3.5e-4                # paper: H = 3.5e-4 rad per raw step (dkpos.paper.DEPTH_H)
    K: 0.1236                # paper: K = 12.36 cm (dkpos.paper.DEPTH_K_M)
    O: 0.037                 # paper: O = 3.7 cm (dkpos.paper.DEPTH_O_M)
    L: 1.18                  # paper: L = 1.18 rad (dkpos.paper.DEPTH_L)
    # Burrus's inverse model d = 1 / (a raw + b), used with kind: inverse.
    a: -0.0030711016
    b: 3.3309495161
    min_depth: 0.4           # m, nearest usable Kinect v1 reading
    max_depth: 5.0           # m, farthest usable reading

# The paper's 5-DOF arm (dkpos.kinematics.ArmConfig, built by dkpos.kinematics.paper_arm): the simulated robot
# and the model the inverse kinematics drives. Lengths in metres, angles in degrees.
arm:
  waist_length_m: 0.076      # paper, "Kinematics analysis": the waist length is 76 mm (dkpos.paper.WAIST_LENGTH_M)
  # r1, r2, r3: named in the paper, values not given. Ours: the paper's target centroid (214.2, -3.9, 825.0) mm
  # lies 0.78 m from J2, well inside the 0.05-0.85 m wrist shell.
  arm_length_m: 0.45         # r1, J2 -> J3
  forearm_length_m: 0.40     # r2, J3 -> J4 (wrist pitch axis)
  wrist_length_m: 0.15       # r3, J4 axis -> end-effector centre (gripper centre, the tool frame origin)
  # Joint limits J1..J5 (not in the paper): full waist turn, arm above the mounting plane, elbow +-150,
  # wrist pitch +-135, full wrist roll.
  qlim_low_deg: [-180.0, 0.0, -150.0, -135.0, -180.0]
  qlim_high_deg: [180.0, 180.0, 150.0, 135.0, 180.0]
  home_deg: [0.0, 90.0, -90.0, 0.0, 0.0]   # upper arm vertical, forearm and gripper horizontal, forward
  preferred_pitch_deg: 0.0   # the tool pitch the arm's closed-form IK keeps (the closed loop: control.preferred_pitch_deg)

# The vision stage (dkpos.vision.config.VisionConfig). The segmentation here is the run's; VisionConfig()'s
# own defaults are generic (Otsu, fusion 0.5/0.5, the bright side) and serve dkpos.vision.TargetSegmenter.
vision:
  motion:                    # end-effector motion masks (paper, "End-effector motion estimation")
    threshold: 0.0118        # paper, "Experiments": binary threshold T = 0.0118 on gray in [0,1] (dkpos.paper.MOTION_THRESHOLD)
    median_ksize: 3          # paper: median filtering (window not stated)
    morph_ksize: 3           # paper: erosion and dilation "to remove holes" (element not stated)
    morphology: [open, close]
    temperature: null        # the vision modules' soft masks; the pipeline's soft mode is set_soft(), so null here
  segment:                   # paper, "Image preprocessing": gray -> median -> morphology -> Canny fusion -> threshold
    median_ksize: 3          # paper: median filtering (window not stated)
    morph_ksize: 3           # paper: mathematical morphology (element not stated)
    morphology: [open]
    canny_low: 50.0          # 8-bit Sobel units (not stated in the paper; the common 1:3 ratio)
    canny_high: 150.0
    l2_gradient: false
    fusion_alpha: 1.0        # paper: weighted fusion of the image and its Canny edges (weights not stated);
    fusion_beta: 1.0         #   at full weight the object boundaries close the regions
    threshold: fixed         # otsu | fixed | adaptive (the method is not stated); the simulator's targets are dark
    fixed_threshold: 68.0    # 8-bit gray between the darkest background (~75) and the targets (< 70)
    adaptive_block: 11       # for threshold: adaptive
    adaptive_c: 2.0
    invert: true             # the target is the dark side
    largest: true            # keep the largest 8-connected component
    reclaim_edges: 40        # the rim the fused edges brightened rejoins the region (gray levels)
    min_area_px: 40          # a smaller region is "target not found"
    temperature: null
  centroid_polarity: auto    # TC weights: auto | bright | dark

end_effector:
  observation: motion_color  # motion-gated colour marker; "motion" = the paper's plain moving-blob centroid
  hue_deg: 25.0              # the gripper marker (orange in the simulator), degrees
  hue_tolerance_deg: 18.0    # half-width of the hue band
  min_saturation: 0.55       # HSV saturation and value in [0, 1]
  min_value: 0.45
  motion_reach_px: 4         # a colour blob counts as moving if motion lies this close (pixels)
  radius_m: 0.03             # gripper sphere radius, for the known-radius fit
  min_visible_fraction: 0.4  # blob area / expected area below this: occluded, not observed
  min_blob_px: 8
  fit_inlier_m: 0.008        # sphere-fit inliers within this of the surface (at 1 m; grows with depth^2)
  fit_max_rms_m: 0.004       # a blob whose inliers fit worse than this is not the gripper (at 1 m)
  fit_min_inliers: 0.8       # share of the blob's points that must be inliers

target:
  depth_frames: 5            # static target: median depth of the first frames
  mask_erode_px: 1           # drop the region's rim, where depth mixes target and background
  sor_k: 25                  # paper, "Point cloud processing": m = 25 neighbours (dkpos.paper.SOR_NEIGHBOURS)
  sor_std_mul: 4.0           # paper: n = 4 standard deviations (dkpos.paper.SOR_STD_MUL)
  simplify_cell_m: 0.01      # paper, "TPC data compression": cube side L (value not stated)
  simplify_keep_ratio: 0.5   # paper: rate xi (value not stated)
  centroid: class_aware      # fit a primitive (the camera sees only the front surface); or surface
  primitive: residual        # the primitive whose fit explains the cloud best ("label": the classifier's)
  label_margin: 1.5          # the classifier's class wins unless another fits 1.5x better
  support_plane: true        # the table plane found around the target is its bottom
  max_fit_offset_m: 0.06     # a fitted centre farther than this from the surface centroid is rejected
  fit_max_points: 4096       # the primitives are fitted to every n-th cleaned point beyond this many (null: all)
  segmentation: paper        # paper (vision.segment, the grey-level chain) | rgbd (support plane + clusters on it)
  tabletop:                  # rgbd segmentation (dkpos.geometry.TabletopConfig); m, deg
    distance_threshold_m: 0.01   # a point this close to the plane is its inlier (Open3D segment_plane)
    num_iterations: 500          # RANSAC hypotheses per frame (the table holds few of the points)
    sample_stride: 16            # every n-th row and column draw and score the hypotheses
    refine_stride: 4             # every n-th row and column carry the least-squares refits
    refine_iterations: 3
    max_tilt_deg: 30.0           # the plane's normal within this of the robot's up axis (when known)
    plane_select: highest        # dominant | lowest | highest: the table over a floor that fills more of the view
    min_plane_fraction: 0.05     # a plane must hold this share of the sampled points
    min_plane_inliers: 50
    min_height_m: 0.01           # heights above the plane of the points that may belong to an object
    max_height_m: 1.0
    depth_step_m2: 0.00285       # and above the Kinect's depth step at their depth, 2.85e-3 z^2 m
    footprint: true              # leave out what stands beyond the plane's footprint (a wall, the arm's base)
    footprint_margin_m: 0.03
    jump_abs_m: 0.01             # neighbours join if |dz| < max(jump_abs_m, jump_rel * z)
    jump_rel: 0.02
    min_pixels: 30               # smaller clusters are speckle
    max_candidates: 16
    width_range_m: [0.02, 0.35]  # plausible footprint width
    height_range_m: [0.02, 0.35] # plausible height above the plane
    max_gap_m: 0.03              # it stands on the plane if its lowest point is at most this high
    expected_radius_m: null
  rgbd_classifier: null        # the rgbd path's recognizer (21 RGB-D features); null: the one shipped with dkpos

# The end-effector particle filter (dkpos.tracking.ParticleFilterConfig); pixels, one frame per step.
tracking:
  num_particles: 100         # paper, "End-effector state estimation": M = 100 (dkpos.paper.NUM_PARTICLES)
  process_noise_var: 10.0    # paper: process noise covariance 10 (px^2) (dkpos.paper.PROCESS_NOISE_VAR)
  measurement_noise_var: 1.0 # paper: measurement noise covariance 1 (px^2) (dkpos.paper.MEASUREMENT_NOISE_VAR)
  motion_model: position     # paper: the state is the EEC position (random walk); or position_velocity
  velocity_noise_var: 1.0    # not in the paper: velocity random walk of position_velocity (px^2/frame^2)
  init_position_var: 10.0    # not in the paper: initial cloud around the first observation (Figure 9a)
  init_velocity_var: 4.0     # not in the paper: initial velocity spread of position_velocity (px^2/frame^2)
  resampling: systematic     # systematic | stratified | multinomial | residual | soft | ot
  resample_threshold: 0.5    # resample when ESS < threshold * M
  soft_alpha: 0.5            # Karkus et al. 2018 soft resampling mixture
  soft_method: systematic    # sampler used inside soft resampling
  ot_epsilon: 0.5            # Corenflos et al. 2021 entropic regularisation (cost scaled to the cloud spread)
  ot_iterations: 50          # Sinkhorn iterations
  gate: null                 # not in the paper: ignore observations more than gate predictive sd away (null: never)
  reinit_after: 3            # not in the paper: re-draw the cloud after this many gated observations in a row
  learnable_noise: false     # noise variances as nn.Parameters
  prior_position: [319.5, 239.5]  # estimate before the first observation (Kinect 640x480 centre)

control:                     # dkpos.pipeline.control.ControlConfig (the paper gives no controller)
  gain: 0.5                  # fraction of the remaining error commanded per frame
  max_step_m: 0.02           # largest commanded EE step per frame
  max_frames: 150            # closed-loop frame budget (the paper's video has 73 frames)
  settle_frames: 3           # consecutive frames within tolerance before "positioned"
  tolerance_fraction: 0.5    # stop once the estimated error is within half the permissible one
  preferred_pitch_deg: 0.0   # tool approach elevation (deg) the closed form keeps; replaces arm.preferred_pitch_deg
  min_motion_frames: 4       # frames of commanded motion before the arm counts as "never moved"
  ik: auto                   # auto (the robot's own solver: the paper arm's closed form) | closed_form | dls (any chain)

permissible_mm: [20.0, 25.0, 20.0]   # paper, "Positioning experiment": 20, 25, 20 mm along x, y, z (dkpos.paper.PERMISSIBLE_MM)
T_base_cam: null             # camera pose (row-major 4x4, m) when the data carries none; null: the data's
classifier: null             # a checkpoint; null = the model shipped with dkpos
goal_from: measurement       # what re-aims the goal: measurement (the frame's EEC) | particle_centre
seed: 0                      # the pipeline's own randomness (particle filter)
