# Recording readers (dkpos.io.config.RecordingConfig). Used by `dkpos run --input` and
# `dkpos evaluate --input`.

# auto | native | freenect | tum | pcd ("auto" looks for sequence.json, INDEX.txt, rgb.txt, *.pcd)
format: auto
# Hz; null = from the folder (dkpos.json, else 1 / median frame interval). Kinect v1: 30 Hz.
fps: null
# seconds; largest RGB-depth gap paired (TUM associate.py default)
max_time_difference: 0.02
# skip | raise: what a corrupt frame does
on_error: skip
# auto | little | big: byte order of libfreenect depth PGMs (record writes little-endian on x86)
byteorder: auto
# TUM depth PNG units per metre
depth_scale: 5000.0
# decoding threads; null = usable CPUs, at most 4
num_workers: null
# null = camera_name's, else the recording's camera, else the format default. Example override:
# camera: {fx: 594.21, fy: 591.04, cx: 339.31, cy: 242.74, width: 640, height: 480,
#          depth: {kind: tan, H: 0.00035, K: 0.1236, O: 0.037, L: 1.18}}
camera: null
# the camera by name: a preset (kinect_v1, primesense, tum, tum_fr1, tum_fr2, tum_fr3, nyu_v2:
# dkpos.geometry.cameras) or a camera file (YAML/JSON); null = none
camera_name: null
