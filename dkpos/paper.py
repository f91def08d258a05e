"""The paper's constants, each once, named, with the section of the paper that gives it.

Every config field and function default that takes one of these values uses the name, so changing
a paper value (or finding where one is used) starts here; the YAML files in ``configs/`` repeat the
values with the same section names in their comments. Values the paper leaves open (window sizes,
link lengths r1-r3, the segmentation threshold, ...) are ours and live beside the field that takes
them, never here.

Units are those of the paper, converted where the code works in SI units (metres, radians): each
name says its unit.
"""

from __future__ import annotations

__all__ = [
    "MOTION_THRESHOLD",
    "SOR_NEIGHBOURS",
    "SOR_STD_MUL",
    "NUM_PARTICLES",
    "PROCESS_NOISE_VAR",
    "MEASUREMENT_NOISE_VAR",
    "PERMISSIBLE_MM",
    "TARGET_CENTROID_MM",
    "WAIST_LENGTH_M",
    "DEPTH_H",
    "DEPTH_K_M",
    "DEPTH_O_M",
    "DEPTH_L",
    "TC_PIXEL",
    "VIDEO_FRAMES",
    "NET_SIZES",
    "CLASS_VALUES",
    "LEARNING_RATE",
    "LR_INCREASE",
    "LR_DECREASE",
    "MOMENTUM",
    "GOAL_MSE",
    "MAX_EPOCHS",
    "KINDS_PER_CLASS",
    "VIEWS_PER_OBJECT",
]

# ----------------------------------------------------------------------------- "Experiments"

#: "The binary threshold T is set to 0.0118": three-frame differencing of the end-effector's motion
#: ("End-effector motion estimation"), on gray in [0, 1] (about 3/255).
MOTION_THRESHOLD: float = 0.0118

# ----------------------------------------------------------------------------- "End-effector state estimation"

#: M = 100 particles.
NUM_PARTICLES: int = 100
#: Process noise covariance 10 (pixels^2).
PROCESS_NOISE_VAR: float = 10.0
#: Measurement noise covariance 1 (pixels^2).
MEASUREMENT_NOISE_VAR: float = 1.0

# ----------------------------------------------------------------------------- "Point cloud processing"

#: Statistical outlier removal: m = 25 neighbours (PCL's ``setMeanK``).
SOR_NEIGHBOURS: int = 25
#: Statistical outlier removal: n = 4 standard deviations above the mean distance (PCL's ``setStddevMulThresh``).
SOR_STD_MUL: float = 4.0

# ----------------------------------------------------------------------------- "Point cloud acquisition"

#: Kinect v1 depth model ``d = K tan(H d_raw + L) - O``: H = 3.5e-4 rad per raw step.
DEPTH_H: float = 3.5e-4
#: K = 12.36 cm.
DEPTH_K_M: float = 0.1236
#: O = 3.7 cm.
DEPTH_O_M: float = 0.037
#: L = 1.18 rad.
DEPTH_L: float = 1.18

# ----------------------------------------------------------------------------- "Kinematics analysis"

#: "The waist length is 76 mm" (the J2 axis above the base origin).
WAIST_LENGTH_M: float = 0.076

# ----------------------------------------------------------------------------- "Positioning experiment"

#: Maximum permissible errors along x, y, z (mm).
PERMISSIBLE_MM: tuple[float, float, float] = (20.0, 25.0, 20.0)
#: The target centroid in the base frame (mm, Table 4).
TARGET_CENTROID_MM: tuple[float, float, float] = (214.2, -3.9, 825.0)
#: "There are 73 frames in total" (the experiment's video).
VIDEO_FRAMES: int = 73

# ----------------------------------------------------------------------------- "Target recognition experiment"

#: The target centroid appears at pixel (507, 306) (u, v) of the 640x480 image.
TC_PIXEL: tuple[float, float] = (507.0, 306.0)

# ----------------------------------------------------------------------------- "Neural network recognition"

#: The BP network: 7 inputs, 20 and 3 hidden neurons, 3 outputs.
NET_SIZES: tuple[int, int, int, int] = (7, 20, 3, 3)
#: "The normalized values of the output are 0.1, 0.2 and 1" (cylinder, square object, sphere).
CLASS_VALUES: tuple[float, float, float] = (0.1, 0.2, 1.0)
#: traingdx: initial learning rate 0.01.
LEARNING_RATE: float = 0.01
#: traingdx: learning-rate increase ratio 1.05.
LR_INCREASE: float = 1.05
#: traingdx: learning-rate decrease ratio 0.7.
LR_DECREASE: float = 0.7
#: traingdx: momentum constant 0.8.
MOMENTUM: float = 0.8
#: Training stops at a mean squared error of 10^-7 ...
GOAL_MSE: float = 1e-7
#: ... or after at most 10,000 iterations.
MAX_EPOCHS: int = 10_000

# ----------------------------------------------------------------------------- "Object recognition"

#: The 1000-sample protocol: 30 cylinders, 10 boxes ("square objects"), 10 spheres ...
KINDS_PER_CLASS: tuple[int, int, int] = (30, 10, 10)
#: ... each seen from 20 viewing angles.
VIEWS_PER_OBJECT: int = 20
