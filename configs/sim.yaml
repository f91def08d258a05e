# dkpos.sim: the simulated Kinect v1 experiment (dkpos.sim.config.SimConfig).
# Paper values are marked "paper"; everything else is ours and says why.

# "Point cloud acquisition": d = K tan(H d_raw + L) - O, H = 3.5e-4, K = 12.36 cm, O = 3.7 cm,
# L = 1.18 (paper). Alternatives: magnenat (unrounded fit), burrus (1 / (a raw + b)).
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
  num_frames: 73                  # paper: "There are 73 frames in total"
  camera_eye_m: [-0.35, -0.75, 1.65]  # ours: behind/right of the arm, 1.2 m from the target
  tc_pixel: [507.0, 306.0]        # paper: the TC appears at (507, 306)
  eec_start_m: [0.25, 0.24, 0.89] # ours: above the table, 26 cm from the target, within reach

shapes:                           # paper, "Object recognition": the 1000-sample protocol
  kinds_per_class: [30, 10, 10]   # cylinders, boxes ("square objects"), spheres
  views: 20                       # viewing angles per object
  window: 96                      # ours: image window (pixels) around the target
  focal_scale: 0.5                # ours: a crop of the Kinect's 320x240 mode
  distance_m: [0.85, 1.15]        # ours: the Kinect about 1 m from the object
  elevation_deg: [10.0, 55.0]     # ours: camera elevation range
  table_color: [0.8, 0.68, 0.52]

fps: 30.0                         # Kinect v1 frame rate
image_scale: 1                    # ours: 1 = 640x480; 2 or 4 render quick previews
