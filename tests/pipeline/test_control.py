import math

import torch

from dkpos.kinematics import paper_arm, paper_arm_home
from dkpos.pipeline.control import ControlConfig, control_step


def _home(batch):
    return paper_arm_home().to(torch.float64).expand(batch, -1).clone()


def test_iterated_steps_reach_reachable_goals():
    arm = paper_arm()
    q = _home(16)
    g = torch.Generator().manual_seed(0)
    start = arm.forward_kinematics(q)[:, :3, 3]
    goal = start + (torch.rand(16, 3, generator=g, dtype=torch.float64) - 0.5) * 0.4
    cfg = ControlConfig()
    for _ in range(60):
        prev = arm.forward_kinematics(q)[:, :3, 3]
        step = control_step(arm, q, goal, cfg)
        q = step.q
        moved = (arm.forward_kinematics(q)[:, :3, 3] - prev).norm(dim=-1)
        assert bool((moved <= cfg.max_step_m + 1e-9).all()), "step limit exceeded"
    err = (arm.forward_kinematics(q)[:, :3, 3] - goal).norm(dim=-1)
    assert float(err.max()) < 1e-4


def test_unreachable_goal_is_flagged_and_joints_held():
    arm = paper_arm()
    q = _home(2)
    goal = torch.tensor([[5.0, 0.0, 0.5], [0.3, 0.0, 0.6]], dtype=torch.float64)
    cfg = ControlConfig(max_step_m=10.0, gain=1.0)
    step = control_step(arm, q, goal, cfg)
    assert not bool(step.reachable[0]) and bool(step.reachable[1])
    torch.testing.assert_close(step.q[0], q[0])
    assert torch.isfinite(step.q).all()


def test_inactive_samples_keep_their_joints():
    arm = paper_arm()
    q = _home(3)
    goal = arm.forward_kinematics(q)[:, :3, 3] + torch.tensor([0.05, 0.0, 0.0], dtype=torch.float64)
    step = control_step(arm, q, goal, ControlConfig(), active=torch.tensor([True, False, True]))
    torch.testing.assert_close(step.q[1], q[1])
    assert not torch.allclose(step.q[0], q[0])


def test_dls_variant_moves_towards_the_goal():
    arm = paper_arm()
    q = _home(4)
    p0 = arm.forward_kinematics(q)[:, :3, 3]
    goal = p0 + torch.tensor([0.0, 0.05, -0.05], dtype=torch.float64)
    step = control_step(arm, q, goal, ControlConfig(ik="dls", gain=1.0, max_step_m=1.0))
    p1 = arm.forward_kinematics(step.q)[:, :3, 3]
    assert float((p1 - goal).norm(dim=-1).max()) < 1e-5
    assert math.isfinite(float(step.q.sum()))
