# Kinect v1 depth camera (dkpos.geometry.KinectV1); load with
#   dkpos.config.load_config(KinectV1, "configs/camera.yaml", ["depth.kind=inverse"])
# Intrinsics: Burrus's depth-camera calibration (REFERENCE.md), pixels.
fx: 594.21
fy: 591.04
cx: 339.31
cy: 242.74
width: 640
height: 480
# IR -> RGB camera baseline along x (m), used by register_depth.
rgb_offset: 0.025
depth:
  # Paper, "Point cloud acquisition": d = K tan(H d_raw + L) - O.
  kind: tan
  H: 3.5e-4      # rad per raw step (paper)
  K: 0.1236      # m (paper: 12.36 cm)
  O: 0.037       # m (paper: 3.7 cm)
  L: 1.18        # rad (paper)
  # Burrus's inverse model d = 1 / (a raw + b), used when kind: inverse.
  a: -0.0030711016
  b: 3.3309495161
  min_depth: 0.4  # m, nearest usable Kinect v1 reading
  max_depth: 5.0  # m, farthest usable reading
