"""The robot registry: every registered Robot is complete and consistent."""

import math

import pytest
import torch

from dkpos.kinematics import (
    PAPER_ARM_HOME,
    ROBOTS,
    ArmConfig,
    ClosedFormSolver,
    DLSResult,
    Robot,
    dls_ik,
    panda,
    paper_arm,
    paper_arm_home,
    paper_robot,
    puma560,
    robot,
    ur5,
)
from dkpos.sim.arm import arm_segments

NAMES = sorted(ROBOTS)


@pytest.fixture(params=NAMES)
def bot(request) -> Robot:
    return robot(request.param)


def test_registry_names_its_robots():
    assert {"paper_arm", "puma560", "panda", "ur5"} <= set(NAMES)
    for name in NAMES:
        assert robot(name).name == name
    with pytest.raises(ValueError, match="unknown name"):
        robot("no_such_arm")


def test_home_and_every_configuration_within_the_limits(bot):
    assert bot.home.shape == (bot.n,) and bot.home.dtype == torch.float64
    assert bot.qlim.shape == (bot.n, 2)
    assert torch.equal(bot.config("home"), bot.home)
    for name, q in bot.configurations.items():
        assert q.shape == (bot.n,), name
        assert bool(bot.chain.within_limits(q)), name


def test_ik_reaches_the_home_position(bot):
    target = bot.chain.forward_kinematics(bot.home[None])[:, :3, 3]
    starts = torch.stack([bot.home, bot.chain.clamp(bot.home + 0.2), bot.chain.clamp(bot.home - 0.2)])
    sol = bot.ik(bot.chain, target.expand(3, 3), starts)
    assert isinstance(sol, DLSResult)
    assert sol.q.shape == (3, bot.n)
    assert bool(sol.converged.all())
    reached = bot.chain.forward_kinematics(sol.q)[:, :3, 3]
    assert float((reached - target).norm(dim=-1).max()) < 1e-6
    assert bool(bot.chain.within_limits(sol.q).all())


def test_radii_match_the_drawn_segments(bot):
    a, b, r = arm_segments(bot, bot.home[None])
    S = a.shape[-2] - 1  # the last segment is the gripper sphere
    assert len(bot.link_radii) == S
    assert r.tolist() == [*bot.link_radii, bot.gripper_radius]
    assert all(0 < v < 0.2 for v in r.tolist())


def test_public_chains_and_home_unchanged_by_the_robots():
    for make, factory in ((paper_arm, "paper_arm"), (puma560, "puma560"), (panda, "panda"), (ur5, "ur5")):
        chain, rob = make(), robot(factory)
        for key, value in chain.dh_table().items():
            assert torch.equal(value, rob.chain.dh_table()[key]), (factory, key)
        assert torch.equal(chain.qlim, rob.chain.qlim) and torch.equal(chain.tool, rob.chain.tool)
    assert torch.equal(paper_robot().home, paper_arm_home())
    assert paper_robot().home.tolist() == list(PAPER_ARM_HOME)


def test_paper_robot_follows_its_config():
    cfg = ArmConfig(arm_length_m=0.5, home_deg=[10.0, 80.0, -90.0, 0.0, 0.0], preferred_pitch_deg=15.0)
    rob = paper_robot(cfg)
    assert float(rob.chain.dh_table()["a"][1]) == 0.5
    torch.testing.assert_close(rob.home, paper_arm_home(config=cfg))
    assert isinstance(rob.ik, ClosedFormSolver)
    assert rob.ik.preferred_pitch == 15.0 * math.pi / 180.0


def test_closed_form_solver_is_the_position_closed_form():
    from dkpos.kinematics import paper_arm_ik_position

    chain = paper_arm()
    q = chain.random_configurations(20, torch.Generator().manual_seed(0))
    p = chain.forward_kinematics(q)[:, :3, 3]
    p[3] = float("nan")
    res = paper_arm_ik_position(p, 0.2, q_ref=q, chain=chain)
    sol = ClosedFormSolver(preferred_pitch=0.2)(chain, p, q)
    assert torch.equal(sol.q, res.q) and torch.equal(sol.converged, res.valid)
    assert torch.equal(sol.position_error, res.position_error)
    assert not bool(sol.converged[3]) and int(sol.iterations.sum()) == 0


def test_robot_rejects_inconsistent_records():
    chain = puma560()
    home = torch.zeros(6, dtype=torch.float64)
    ok = {"name": "x", "chain": chain, "home": home, "ik": dls_ik, "link_radii": (0.05,), "gripper_radius": 0.03}
    Robot(**ok)
    with pytest.raises(ValueError, match="home"):
        Robot(**{**ok, "home": torch.zeros(5, dtype=torch.float64)})
    with pytest.raises(ValueError, match="home"):
        Robot(**{**ok, "home": torch.full((6,), 4.0, dtype=torch.float64)})  # outside the limits
    with pytest.raises(ValueError, match="link_radii"):
        Robot(**{**ok, "link_radii": (0.05, -1.0)})
    with pytest.raises(ValueError, match="gripper_radius"):
        Robot(**{**ok, "gripper_radius": float("nan")})
    with pytest.raises(TypeError, match="ik"):
        Robot(**{**ok, "ik": None})
    with pytest.raises(ValueError, match="configurations"):
        Robot(**{**ok, "configurations": {"home": home}})
    with pytest.raises(KeyError, match="qq"):
        Robot(**ok).config("qq")


def test_control_step_drives_every_robot_with_its_own_solver(bot):
    from dkpos.pipeline.control import ControlConfig, control_step

    q = bot.home[None].expand(2, -1).clone()
    start = bot.chain.forward_kinematics(q)[:, :3, 3]
    goal = start + torch.tensor([[0.0, 0.03, -0.03], [0.02, 0.0, 0.02]], dtype=torch.float64)
    cfg = ControlConfig(gain=1.0, max_step_m=1.0)
    step = control_step(bot, q, goal, cfg)
    assert bool(step.reachable.all())
    reached = bot.chain.forward_kinematics(step.q)[:, :3, 3]
    assert float((reached - goal).norm(dim=-1).max()) < 1e-6


def test_control_step_on_the_paper_robot_equals_the_bare_chain():
    from dkpos.pipeline.control import ControlConfig, control_step

    bot = paper_robot()
    q = bot.home[None].expand(4, -1).clone()
    g = torch.Generator().manual_seed(1)
    goal = bot.chain.forward_kinematics(q)[:, :3, 3] + (torch.rand(4, 3, generator=g, dtype=torch.float64) - 0.5)
    for cfg in (ControlConfig(), ControlConfig(preferred_pitch_deg=20.0), ControlConfig(ik="closed_form")):
        a = control_step(bot.chain, q, goal, cfg)
        b = control_step(bot, q, goal, cfg)
        c = control_step(bot.chain, q, goal, cfg, ik=bot.ik)
        for other in (b, c):
            assert torch.equal(a.q, other.q) and torch.equal(a.reachable, other.reachable)
    forced = control_step(bot, q, goal, ControlConfig(ik="dls", gain=1.0, max_step_m=0.05))
    assert bool(forced.reachable.all())
