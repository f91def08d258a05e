# dkpos.sim: the simulated Kinect v1 experiment (dkpos.sim.config.SimConfig), the settings of `dkpos render`.
# Paper values are marked "paper" (dkpos.paper names each); everything else is ours and says why.
# `dkpos render --print-config` prints the resolved settings; every render writes them to config.yaml.

# "Point cloud acquisition": d = K tan(H d_raw + L) - O, H = 3.5e-4, K = 12.36 cm, O = 3.7 cm,
# L = 1.18 (paper; dkpos.paper.DEPTH_H, ...). Alternatives: magnenat (unrounded fit), burrus (1 / (a raw + b)).
depth_model: paper

sensor:
  depth_noise: true
  depth_noise_coeff: 0.001425     # sigma = k z^2 (1/m): Khoshelham & Elberink, Sensors 2012
  edge_dropout: true              # lost readings on the far side of depth jumps
  edge_jump: 0.04                 # relative jump (fraction of z) that counts as an edge
  edge_dropout_prob: 0.6          # ragged Kinect edges: each edge pixel lost with this probability
  grazing_dropout: true
  grazing_angle_deg: 80.0         # incidence past which the IR pattern is not seen
  range_dropout: true             # outside [min_depth, max_depth] of the depth model (0.4-5 m)
  rgb_noise: true
  rgb_noise_std: 0.00392156862745098  # one gray level (1/255); the paper's threshold T = 0.0118 is 3
  rgb_offset: false               # true: RGB from the RGB camera 2.5 cm beside the IR camera
  fast_noise: true                # Gaussian noise from a fixed bank at random offsets (5-10x cheaper)

scene:
  num_frames: 73                  # paper, "Positioning experiment": "There are 73 frames in total" (dkpos.paper.VIDEO_FRAMES)
  camera_eye_m: [-0.35, -0.75, 1.65]  # ours: behind/right of the arm, 1.2 m from the target
  tc_pixel: [507.0, 306.0]        # paper, "Target recognition experiment": the TC appears at (507, 306) (dkpos.paper.TC_PIXEL)
  eec_start_m: [0.25, 0.24, 0.89] # ours: above the table, 26 cm from the target, within reach

shapes:                           # paper, "Object recognition": the 1000-sample protocol (dkpos.sim.ShapeSampleConfig)
  kinds_per_class: [30, 10, 10]   # paper: 30 cylinders, 10 boxes ("square objects"), 10 spheres (dkpos.paper.KINDS_PER_CLASS)
  views: 20                       # paper: 20 viewing angles per object (dkpos.paper.VIEWS_PER_OBJECT)
  window: 192                     # ours: image window (pixels) around the target; holds a 22 cm cylinder at 0.9 m
  focal_scale: 1.0                # ours: the Kinect's full 640x480 resolution, as the paper's images
  distance_m: [0.9, 1.3]          # ours: past the Kinect's 0.8 m near limit to the positioning scenes' 1.3 m
  elevation_deg: [25.0, 55.0]     # ours: a Kinect above and in front of the table looks down at 25-55 degrees
  table_color: [0.8, 0.68, 0.52]
  views_mode: turntable           # ours: one Kinect pose per object, the object turned 360/views between views
  elevation_jitter_deg: 1.0       # ours: turntable jitter per view (+-), the object put back within ~1 cm
  distance_jitter_m: 0.01

fps: 30.0                         # Kinect v1 frame rate
image_scale: 1                    # ours: 1 = 640x480; 2 or 4 render quick previews
