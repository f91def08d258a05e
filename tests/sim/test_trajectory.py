"""Approach trajectories: the EEC follows the straight segment to the target, smoothly."""

import math

import pytest
import torch

from dkpos.kinematics import paper_arm
from dkpos.sim import approach_trajectory, cosine_profile, solve_pose
from dkpos.sim.trajectory import tool_pitch


def test_cosine_profile():
    s = cosine_profile(73)
    assert float(s[0]) == 0.0 and float(s[-1]) == pytest.approx(1.0)
    assert bool((s[1:] >= s[:-1]).all())
    # zero velocity at both ends, symmetric
    assert float(s[1] - s[0]) < float(s[37] - s[36]) / 10
    torch.testing.assert_close(s + s.flip(0), torch.ones_like(s))
    assert cosine_profile(1).tolist() == [1.0]
    with pytest.raises(ValueError, match="num_frames"):
        cosine_profile(0)


def test_solve_pose_reaches_with_pitch():
    arm = paper_arm()
    g = torch.Generator().manual_seed(0)
    q_true = arm.random_configurations(64, generator=g).double()
    q_true[:, 3] = -q_true[:, 1] - q_true[:, 2]  # horizontal approach
    ok = arm.within_limits(q_true)
    q_true = q_true[ok]
    p = arm.forward_kinematics(q_true)[:, :3, 3]
    q0 = q_true + 0.05 * torch.randn(q_true.shape, generator=g, dtype=torch.float64)
    q, err = solve_pose(arm, p, q0, pitch=0.0, iterations=200)
    good = err < 1e-6  # a few starts near joint limits or singularities converge slower
    assert float(good.double().mean()) > 0.9
    pitch = tool_pitch(arm.forward_kinematics(q[good]))
    assert float(pitch.abs().max()) < 1e-4


def test_approach_is_a_straight_line_to_the_goal():
    arm = paper_arm()
    start = torch.tensor([[0.25, 0.24, 0.89], [0.20, -0.25, 0.85]], dtype=torch.float64)
    goal = torch.tensor([[0.2142, -0.0039, 0.825], [0.26, 0.02, 0.80]], dtype=torch.float64)
    seed = torch.tensor([[0.8, 2.1, -1.05, -1.05, 0.0], [-0.8, 2.1, -1.05, -1.05, 0.0]], dtype=torch.float64)
    q, err = approach_trajectory(arm, start, goal, seed, num_frames=20)
    assert q.shape == (2, 20, 5)
    assert float(err.max()) < 1e-4
    eec = arm.forward_kinematics(q)[..., :3, 3]
    torch.testing.assert_close(eec[:, 0], start, atol=1e-4, rtol=0)
    torch.testing.assert_close(eec[:, -1], goal, atol=1e-4, rtol=0)
    # distance from the segment
    u = (goal - start) / (goal - start).norm(dim=-1, keepdim=True)
    rel = eec - start[:, None]
    perp = rel - (rel * u[:, None]).sum(-1, keepdim=True) * u[:, None]
    assert float(perp.norm(dim=-1).max()) < 1e-4
    assert float(tool_pitch(arm.forward_kinematics(q)).abs().max()) < math.radians(0.5)


def test_bad_input():
    arm = paper_arm()
    with pytest.raises(ValueError, match="position"):
        solve_pose(arm, torch.zeros(3), torch.zeros(1, 5))
    with pytest.raises(ValueError, match="q0"):
        solve_pose(arm, torch.zeros(2, 3), torch.zeros(1, 5))
    with pytest.raises(ValueError, match="goal"):
        approach_trajectory(arm, torch.zeros(2, 3), torch.zeros(1, 3), torch.zeros(2, 5))
