import math

import numpy as np
import pytest
import torch

from dkpos.kinematics import DHChain, DHLink


def rtb_robot(chain: DHChain):
    """An independent roboticstoolbox-python model of ``chain`` (pure standard or pure modified DH)."""
    import roboticstoolbox as rtb
    from spatialmath import SE3

    links = []
    for link in chain.links:
        kw = dict(a=link.a, alpha=link.alpha, offset=link.offset, qlim=list(link.limits))
        if link.modified:
            cls = rtb.PrismaticMDH if link.prismatic else rtb.RevoluteMDH
        else:
            cls = rtb.PrismaticDH if link.prismatic else rtb.RevoluteDH
        if link.prismatic:
            assert link.d == 0.0, "rtb prismatic links have no constant d"
            kw["theta"] = link.theta
        else:
            assert link.theta == 0.0, "rtb revolute links have no constant theta"
            kw["d"] = link.d
        links.append(cls(**kw))
    return rtb.DHRobot(links, base=SE3(chain.base.numpy()), tool=SE3(chain.tool.numpy()))


def random_transform(rng: np.random.Generator) -> torch.Tensor:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-0.5, 0.5, 3)
    return torch.from_numpy(T)


def prismatic_chain(modified: bool, rng: np.random.Generator) -> DHChain:
    """A 4-link chain with revolute and prismatic joints, offsets, base and tool."""
    u = rng.uniform
    links = [
        DHLink(a=u(-0.3, 0.3), alpha=u(-2, 2), d=u(-0.3, 0.3), offset=u(-1, 1), modified=modified),
        DHLink(
            a=u(-0.3, 0.3),
            alpha=u(-2, 2),
            theta=u(-1, 1),
            offset=u(-0.1, 0.1),
            prismatic=True,
            qlim=(0.0, 0.5),
            modified=modified,
        ),
        DHLink(a=u(-0.3, 0.3), alpha=u(-2, 2), d=u(-0.3, 0.3), offset=u(-1, 1), modified=modified),
        DHLink(a=u(-0.3, 0.3), alpha=u(-2, 2), theta=u(-1, 1), prismatic=True, qlim=(-0.2, 0.3), modified=modified),
    ]
    return DHChain(links, base=random_transform(rng), tool=random_transform(rng), name="prismatic_test")


def numpy_dh(chain: DHChain, q: np.ndarray) -> np.ndarray:
    """Hand-multiplied DH matrices in NumPy (independent of dkpos' implementation): (B,4,4)."""

    def rz(t):
        c, s = math.cos(t), math.sin(t)
        return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])

    def rx(t):
        c, s = math.cos(t), math.sin(t)
        return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])

    def tz(d):
        T = np.eye(4)
        T[2, 3] = d
        return T

    def tx(a):
        T = np.eye(4)
        T[0, 3] = a
        return T

    out = []
    for qi in q:
        T = chain.base.numpy().copy()
        for link, v in zip(chain.links, qi):
            theta = link.theta + (0.0 if link.prismatic else v + link.offset)
            d = link.d + (v + link.offset if link.prismatic else 0.0)
            if link.modified:
                A = tx(link.a) @ rx(link.alpha) @ rz(theta) @ tz(d)
            else:
                A = rz(theta) @ tz(d) @ tx(link.a) @ rx(link.alpha)
            T = T @ A
        out.append(T @ chain.tool.numpy())
    return np.stack(out)


@pytest.fixture
def tgen():
    return torch.Generator().manual_seed(1234)
