import pytest

from dkpos.geometry.camera import KinectV1
from dkpos.sim import default_scene


def scaled_camera(factor: int = 4) -> KinectV1:
    """The Kinect v1 intrinsics at 1/factor resolution (same field of view), for fast tests."""
    c = KinectV1()
    return KinectV1(
        fx=c.fx / factor,
        fy=c.fy / factor,
        cx=(c.cx + 0.5) / factor - 0.5,
        cy=(c.cy + 0.5) / factor - 0.5,
        width=c.width // factor,
        height=c.height // factor,
    )


@pytest.fixture(scope="session")
def paper_scene():
    return default_scene()


@pytest.fixture
def small_camera():
    return scaled_camera(4)
