import numpy as np
import pytest
import torch

from dkpos.kinematics import panda, paper_arm, puma560, to_pytorch_kinematics, ur5
from tests.kinematics.conftest import prismatic_chain

CHAINS = {
    "paper_arm": paper_arm,
    "puma560": puma560,
    "ur5": ur5,
    "panda": panda,
    "prismatic_std": lambda: prismatic_chain(False, np.random.default_rng(5)),
    "prismatic_mdh": lambda: prismatic_chain(True, np.random.default_rng(6)),
}


@pytest.mark.parametrize("name", list(CHAINS))
def test_bridge_matches_fk_and_jacobian(name, tgen):
    chain = CHAINS[name]()
    pk_chain = to_pytorch_kinematics(chain)
    q = chain.random_configurations(100, tgen)
    T_pk = pk_chain.forward_kinematics(q).get_matrix()
    torch.testing.assert_close(T_pk, chain.forward_kinematics(q), rtol=0, atol=1e-12)
    torch.testing.assert_close(pk_chain.jacobian(q), chain.jacobian(q), rtol=0, atol=1e-12)
    # the intermediate pk frames are our link frames (standard DH, where link frames are DH frames)
    if chain.convention == "standard" and name != "prismatic_std":
        frames = pk_chain.forward_kinematics(q, end_only=False)
        ours = chain.link_frames(q)
        torch.testing.assert_close(frames["base"].get_matrix(), ours[:, 0], rtol=0, atol=1e-12)


def test_bridge_names_limits_dtype():
    chain = paper_arm()
    pk_chain = to_pytorch_kinematics(chain, dtype=torch.float32)
    assert pk_chain.get_joint_parameter_names() == list(chain.joint_names)
    low, high = pk_chain.get_joint_limits()
    np.testing.assert_allclose(np.stack([low, high], 1), chain.qlim.numpy(), atol=1e-12)
    q = chain.random_configurations(4).float()
    assert pk_chain.forward_kinematics(q).get_matrix().dtype == torch.float32
    with pytest.raises(TypeError, match="chain"):
        to_pytorch_kinematics("paper_arm")


def test_bridge_copies_current_parameters(tgen):
    chain = paper_arm(learnable=True)
    with torch.no_grad():
        chain.a[1] += 0.02
        chain.offset[2] += 0.01
    pk_chain = to_pytorch_kinematics(chain)
    q = chain.random_configurations(10, tgen)
    torch.testing.assert_close(
        pk_chain.forward_kinematics(q).get_matrix(), chain.forward_kinematics(q).detach(), rtol=0, atol=1e-12
    )
