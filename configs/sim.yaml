# dkpos.sim: the simulated Kinect v1 experiment (dkpos.sim.config.SimConfig), the settings of `dkpos render`.
# Paper values are marked "paper" (dkpos.paper names each); everything else is ours and says why.
# `dkpos render --print-config` prints the resolved settings; every render writes them to config.yaml.

# "Point cloud acquisition": d = K tan(H d_raw + L) - O, H = 3.5e-4, K = 12.36 cm, O = 3.7 cm,
# L = 1.18 (paper; dkpos.paper.DEPTH_H, ...). Alternatives: magnenat (unrounded fit), burrus (1 / (a raw + b)).
depth_model: paper

sensor:                           # the Kinect v1 as measured on real captures (dkpos sim-realism; docs/DESIGN.md)
  depth_noise: true
  depth_noise_coeff: 0.001425     # sigma = k z^2 (1/m): Khoshelham & Elberink, Sensors 2012
  noise_correlation_px: 1.5       # the disparity comes from correlating pattern windows: neighbours share errors
  range_dropout: true
  min_range_m: 0.5                # nearest reading of real captures
  max_range_m: 8.0                # farthest: 6.7-9.3 m in TUM and NYU v2
  speckle_dropout: true           # holes where the pattern is not recovered (IR-dark material, speckle)
  speckle_rate: 0.01              # share of a surface seen head-on (real: 0.2-1.3% away from edges and borders)
  speckle_scale_m: 0.04           # blob size on the surface (5-20 px holes at 1-3 m)
  grazing_dropout: true
  grazing_start_deg: 70.0         # the loss rises past this incidence ...
  grazing_exponent: 4.0           # ... as ((theta - 70) / 20)^4: real frames lose 0-2% at 70-80 deg
  projector_shadow: true          # background the IR projector cannot light is lost
  projector_baseline_m: 0.075     # projector 7.5 cm along the IR camera's +x: shadows on the image-left
  shadow_margin_px: 2.0           # the lost band reaches past the geometric shadow (window overlap; NYU: 1.12x)
  edge_effects: true              # foreground silhouettes widened, ragged, mixed or lost
  edge_jump: 0.04                 # relative jump (fraction of z) that counts as a silhouette
  edge_widening_px: 1.0           # foreground wider in depth than in colour (real: 0.8 px off the shadow side)
  edge_jitter_px: 0.5             # raggedness of the edge
  mixed_pixel_prob: 0.1           # the next background pixel reads a depth between the two ...
  edge_dropout_prob: 0.25         # ... or is lost
  registered_border_px: [14, 33, 14, 13]  # left, right, top, bottom: no depth there in registered streams (TUM, PCL)
  raw_border_px: [0, 8, 0, 0]     # raw streams: the IR image's last 8 columns (NYU v2 raw)
  rgb_noise: true
  rgb_noise_std: [0.002745098039215686, 0.00392156862745098, 0.00411764705882353]  # R, G, B: 0.7, 1, 1.05 levels
  rgb_noise_correlation_px: 0.8   # demosaicing smooths the noise (real lag-1 correlation 0.36-0.39)
  rgb_gain: 1.0                   # exposure; real captures are 0.45-0.8x as bright as these scenes
  rgb_offset: false               # true: RGB from the RGB camera 2.5 cm beside the IR camera (raw streams)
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
