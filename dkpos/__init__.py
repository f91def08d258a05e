"""dkpos: differentiable Kinect perception and kinematics for autonomous positioning.

The stages live in subpackages (``dkpos.vision``, ``dkpos.recognition``,
``dkpos.tracking``, ``dkpos.geometry``, ``dkpos.kinematics``, ``dkpos.sim``,
``dkpos.io``, ``dkpos.pipeline``, ``dkpos.viz``); importing ``dkpos`` loads
none of the heavy optional dependencies (open3d, matplotlib).
"""

__version__ = "0.1.0"
