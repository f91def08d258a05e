# The paper's 5-DOF arm (dkpos.kinematics.ArmConfig; DH table in dkpos/kinematics/robots.py).
# Lengths in metres, angles in degrees.

# "Kinematics analysis": the waist length is 76 mm (height of the J2 axis above the base origin).
waist_length_m: 0.076
# r1, r2, r3: named in the paper, values not given. Ours: the paper's target centroid
# (214.2, -3.9, 825.0) mm lies 0.78 m from J2, well inside the 0.05-0.85 m wrist shell.
arm_length_m: 0.45       # r1, J2 -> J3
forearm_length_m: 0.40   # r2, J3 -> J4 (wrist pitch axis)
wrist_length_m: 0.15     # r3, J4 axis -> end-effector centre (gripper centre, the tool frame origin)
# Joint limits J1..J5 (not in the paper): full waist turn, arm above the mounting plane,
# elbow +-150, wrist pitch +-135, full wrist roll.
qlim_low_deg: [-180.0, 0.0, -150.0, -135.0, -180.0]
qlim_high_deg: [180.0, 180.0, 150.0, 135.0, 180.0]
# Home configuration J1..J5: upper arm vertical, forearm and gripper horizontal, forward.
home_deg: [0.0, 90.0, -90.0, 0.0, 0.0]
# Position-only IK keeps this tool pitch (approach elevation) when it can.
preferred_pitch_deg: 0.0
