import pytest

from dkpos.geometry.camera import KinectV1
from dkpos.sim import default_scene
from dkpos.sim.renderer import downscaled_camera


def scaled_camera(factor: int = 4) -> KinectV1:
    """The Kinect v1 intrinsics at 1/factor resolution (same field of view), for fast tests."""
    return downscaled_camera(KinectV1(), factor)


@pytest.fixture(scope="session")
def paper_scene():
    return default_scene()


@pytest.fixture
def small_camera():
    return scaled_camera(4)
