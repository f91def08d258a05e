import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.kinematics import DHChain, DHLink, dh_matrix, panda, paper_arm, puma560, ur5
from tests.kinematics.conftest import numpy_dh, prismatic_chain, rtb_robot

PRESETS = {"paper_arm": paper_arm, "puma560": puma560, "ur5": ur5, "panda": panda}


@pytest.mark.parametrize("name", list(PRESETS))
def test_fk_and_jacobian_match_roboticstoolbox(name, tgen):
    chain = PRESETS[name]()
    robot = rtb_robot(chain)
    q = chain.random_configurations(64, tgen)
    T = chain.forward_kinematics(q).numpy()
    J = chain.jacobian(q).numpy()
    F = chain.link_frames(q).numpy()
    # FK is a product of <= 9 rigid 4x4 matrices (rotation entries <= 1, offsets <= ~1 m): any two evaluation orders
    # agree to ~10 ulps of 1 m, the Jacobian's cross products likewise; 1e-12 (~4500 ulps) holds on any kernel
    for i, qi in enumerate(q.numpy()):
        np.testing.assert_allclose(T[i], robot.fkine(qi).A, rtol=0, atol=1e-12)
        np.testing.assert_allclose(J[i], robot.jacob0(qi), rtol=0, atol=1e-12)
        np.testing.assert_allclose(F[i], np.stack([X.A for X in robot.fkine_all(qi)]), rtol=0, atol=1e-12)


def test_presets_match_roboticstoolbox_models(tgen):
    """Our preset tables equal roboticstoolbox's own models (not only our transcription of them)."""
    import roboticstoolbox as rtb

    pairs = [(puma560(), rtb.models.DH.Puma560()), (panda(), rtb.models.DH.Panda()), (ur5(), rtb.models.DH.UR5())]
    for ours, ref in pairs:
        q = ours.random_configurations(16, tgen)
        T = ours.forward_kinematics(q).numpy()
        ref_T = np.stack([ref.fkine(qi).A for qi in q.numpy()])
        np.testing.assert_allclose(T, ref_T, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ours.qlim.numpy(), ref.qlim.T, rtol=0, atol=1e-12)


def test_puma560_zero_pose():
    T = puma560().forward_kinematics(torch.zeros(1, 6, dtype=torch.float64))[0]
    np.testing.assert_allclose(T[:3, 3].numpy(), [0.4521, -0.15005, 0.67183 + 0.4318], atol=1e-5)
    np.testing.assert_allclose(T[:3, :3].numpy(), np.eye(3), atol=1e-12)


@pytest.mark.parametrize("modified", [False, True])
def test_prismatic_offsets_base_tool_match_roboticstoolbox(modified, rng, tgen):
    chain = prismatic_chain(modified, rng)
    robot = rtb_robot(chain)
    q = chain.random_configurations(32, tgen)
    T = chain.forward_kinematics(q).numpy()
    J = chain.jacobian(q).numpy()
    for i, qi in enumerate(q.numpy()):
        np.testing.assert_allclose(T[i], robot.fkine(qi).A, rtol=0, atol=1e-12)
        np.testing.assert_allclose(J[i], robot.jacob0(qi), rtol=0, atol=1e-12)


def test_mixed_conventions_match_hand_multiplied_matrices(rng, tgen):
    u = rng.uniform
    links = [
        DHLink(a=u(-0.3, 0.3), alpha=u(-2, 2), d=u(-0.3, 0.3), theta=u(-1, 1), offset=u(-1, 1)),
        DHLink(a=u(-0.3, 0.3), alpha=u(-2, 2), d=u(-0.3, 0.3), theta=u(-1, 1), prismatic=True, modified=True),
        DHLink(a=u(-0.3, 0.3), alpha=u(-2, 2), d=u(-0.3, 0.3), offset=u(-1, 1), modified=True),
        DHLink(a=u(-0.3, 0.3), alpha=u(-2, 2), d=u(-0.3, 0.3), theta=u(-1, 1), prismatic=True),
    ]
    chain = DHChain(links, base=prismatic_chain(False, rng).base, tool=prismatic_chain(True, rng).tool)
    assert chain.convention == "mixed"
    q = chain.random_configurations(50, tgen)
    np.testing.assert_allclose(chain.forward_kinematics(q).numpy(), numpy_dh(chain, q.numpy()), rtol=0, atol=1e-12)
    # the per-link matrices, composed by hand
    A = chain.link_transforms(q)
    T = chain.base
    for i in range(chain.n):
        T = T @ A[:, i]
    torch.testing.assert_close(T @ chain.tool, chain.forward_kinematics(q), rtol=0, atol=1e-12)
    frames = chain.link_frames(q)
    torch.testing.assert_close(frames[:, -1] @ chain.tool, chain.forward_kinematics(q), rtol=0, atol=1e-12)
    # Jacobian against autograd (rows v from the position, w from dR R^T)
    J = chain.jacobian(q[:4])
    torch.testing.assert_close(J, _autograd_jacobian(chain, q[:4]), rtol=0, atol=1e-10)


def _autograd_jacobian(chain, q):
    """Geometric Jacobian from autograd of FK: v = dp/dq, w = vee(dR/dq R^T)."""
    out = []
    for qi in q:
        Jt = torch.autograd.functional.jacobian(lambda x: chain.forward_kinematics(x[None])[0], qi)  # (4,4,n)
        R = chain.forward_kinematics(qi[None])[0, :3, :3]
        Jv = Jt[:3, 3, :]
        W = torch.einsum("ijk,lj->kil", Jt[:3, :3, :], R)  # dR/dq_k R^T, (n,3,3)
        Jw = torch.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], dim=0)
        out.append(torch.cat([Jv, Jw], dim=0))
    return torch.stack(out)


@pytest.mark.parametrize("name", list(PRESETS))
def test_jacobian_matches_autograd_and_finite_differences(name, tgen):
    chain = PRESETS[name]()
    q = chain.random_configurations(6, tgen)
    J = chain.jacobian(q)
    torch.testing.assert_close(J, _autograd_jacobian(chain, q), rtol=0, atol=1e-10)
    # central differences of the tool position
    h = 1e-6
    eye = torch.eye(chain.n, dtype=torch.float64)
    dp = [
        (chain.forward_kinematics(q + h * eye[k])[:, :3, 3] - chain.forward_kinematics(q - h * eye[k])[:, :3, 3])
        / (2 * h)
        for k in range(chain.n)
    ]
    torch.testing.assert_close(J[:, :3], torch.stack(dp, dim=-1), rtol=0, atol=1e-8)


def test_leading_dims_dtype_device_follow_input(tgen):
    chain = paper_arm()
    q = chain.random_configurations(12, tgen).reshape(3, 4, 5)
    T = chain.forward_kinematics(q)
    assert T.shape == (3, 4, 4, 4)
    torch.testing.assert_close(T.reshape(12, 4, 4), chain.forward_kinematics(q.reshape(12, 5)))
    assert chain.link_frames(q).shape == (3, 4, 6, 4, 4)
    assert chain.jacobian(q).shape == (3, 4, 6, 5)
    T32 = chain.forward_kinematics(q.float())
    assert T32.dtype == torch.float32
    torch.testing.assert_close(T32.double(), T, rtol=0, atol=1e-5)
    c32 = paper_arm().to(torch.float32)
    assert c32.a.dtype == torch.float32 and c32.prismatic.dtype == torch.bool
    assert c32.forward_kinematics(q.float()).dtype == torch.float32
    assert chain.forward_kinematics(torch.zeros(0, 5, dtype=torch.float64)).shape == (0, 4, 4)


def test_link_frames_base_first_and_tool_not_applied(tgen):
    tool = torch.eye(4, dtype=torch.float64)
    tool[2, 3] = 0.1
    base = torch.eye(4, dtype=torch.float64)
    base[:3, 3] = torch.tensor([0.3, -0.2, 0.5])
    chain = paper_arm(base=base, tool=tool)
    q = chain.random_configurations(5, tgen)
    F = chain.link_frames(q)
    torch.testing.assert_close(F[:, 0], base.expand(5, 4, 4))
    torch.testing.assert_close(F[:, -1] @ tool, chain.forward_kinematics(q))
    # J1 origin at the base, J2 axis 76 mm above it
    j2 = base[:3, 3] + torch.tensor([0, 0, 0.076], dtype=torch.float64)
    torch.testing.assert_close(F[:, 1, :3, 3], j2.expand(5, 3))


def test_paper_arm_geometry_and_home():
    from dkpos.kinematics import PAPER_ARM_HOME, PAPER_TARGET_CENTROID, paper_arm_home

    chain = paper_arm()
    assert chain.n == 5 and chain.qlim.shape == (5, 2)
    T0 = chain.forward_kinematics(torch.zeros(1, 5, dtype=torch.float64))[0]
    # at q = 0 the rotation entries are 0, +-1 or cos/sin of the offsets (within 1 ulp of those), so each
    # coordinate is a sum of <= 4 link lengths <= 1 m in some order: <= 4 roundings of 1.1e-16
    np.testing.assert_allclose(T0[:3, 3].numpy(), [0.45 + 0.40 + 0.15, 0, 0.076], atol=1e-15)
    np.testing.assert_allclose(T0[:3, 2].numpy(), [1, 0, 0], atol=1e-15)  # approach forward
    home = paper_arm_home()
    np.testing.assert_allclose(home.numpy(), PAPER_ARM_HOME)
    Th = chain.forward_kinematics(home[None])[0]
    np.testing.assert_allclose(Th[:3, 3].numpy(), [0.55, 0, 0.526], atol=1e-12)
    assert bool(chain.within_limits(home))
    # the paper's target centroid lies well inside the wrist shell
    p = torch.tensor(PAPER_TARGET_CENTROID)
    dist = (p - torch.tensor([0, 0, 0.076])).norm()
    assert 0.3 < dist < 0.45 + 0.40 + 0.15 - 0.1


def test_dh_matrix_conventions_closed_form():
    a, alpha, d, theta = (torch.tensor(v, dtype=torch.float64) for v in (0.3, 0.7, -0.2, 1.1))
    c, s, ca, sa = math.cos(1.1), math.sin(1.1), math.cos(0.7), math.sin(0.7)
    std = dh_matrix(a, alpha, d, theta, False).numpy()
    want_std = [[c, -s * ca, s * sa, 0.3 * c], [s, c * ca, -c * sa, 0.3 * s], [0, sa, ca, -0.2]]
    np.testing.assert_allclose(std[:3], want_std)
    mdh = dh_matrix(a, alpha, d, theta, True).numpy()
    want_mdh = [[c, -s, 0, 0.3], [s * ca, c * ca, -sa, 0.2 * sa], [s * sa, c * sa, ca, -0.2 * ca]]
    np.testing.assert_allclose(mdh[:3], want_mdh)
    both = dh_matrix(a.expand(2), alpha, d, theta, torch.tensor([False, True]))
    np.testing.assert_allclose(both.numpy(), np.stack([std, mdh]))


def test_gradcheck_fk_wrt_q_and_dh_parameters(tgen):
    chain = prismatic_chain(True, np.random.default_rng(3))
    chain.requires_grad_dh()
    q = chain.random_configurations(3, tgen).requires_grad_()
    params = [getattr(chain, f) for f in ("a", "alpha", "d", "theta", "offset")]
    assert all(isinstance(p, torch.nn.Parameter) and p.requires_grad for p in params)
    assert len(list(chain.parameters())) == 5

    assert torch.autograd.gradcheck(lambda q: chain.forward_kinematics(q), (q,))
    assert torch.autograd.gradcheck(lambda q: chain.jacobian(q), (q,))
    assert torch.autograd.gradcheck(lambda q: chain.link_frames(q), (q,))
    # w.r.t. the DH table: functional form through a fresh chain per call
    links = chain.links

    def fk_of_table(a, alpha, d, theta, offset):
        c = DHChain(links, base=chain.base, tool=chain.tool, learnable=True)
        for name, v in zip(("a", "alpha", "d", "theta", "offset"), (a, alpha, d, theta, offset)):
            delattr(c, name)
            setattr(c, name, v)
        return c.forward_kinematics(q.detach())

    table = tuple(getattr(chain, f).detach().clone().requires_grad_() for f in ("a", "alpha", "d", "theta", "offset"))
    assert torch.autograd.gradcheck(fk_of_table, table)


def test_paper_arm_learnable_gradients_flow_in_float32(tgen):
    chain = paper_arm(learnable=True)
    q = chain.random_configurations(4, tgen).float()
    T = chain(q)
    assert T.dtype == torch.float32
    T[:, :3, 3].sum().backward()
    assert chain.a.grad is not None and chain.a.grad.dtype == torch.float64
    assert torch.isfinite(chain.a.grad).all() and chain.a.grad.abs().sum() > 0


def test_cached_constants_follow_parameter_updates(tgen):
    chain = paper_arm()
    q = chain.random_configurations(3, tgen)
    T1 = chain.forward_kinematics(q)
    with torch.no_grad():
        chain.a[1] += 0.01
    T2 = chain.forward_kinematics(q)
    assert (T2 - T1)[:, :3, 3].abs().max() > 1e-3
    ref = paper_arm()
    ref_links = list(ref.links)
    from dataclasses import replace

    ref_links[1] = replace(ref_links[1], a=0.46)
    torch.testing.assert_close(T2, DHChain(ref_links).forward_kinematics(q), rtol=0, atol=1e-14)
    chain.requires_grad_dh(names=("a",))
    assert isinstance(chain.a, torch.nn.Parameter)
    chain.requires_grad_dh(False, names=("a",))
    assert not chain.a.requires_grad
    torch.testing.assert_close(chain.forward_kinematics(q), T2)


def test_limits_helpers(tgen):
    chain = paper_arm()
    q = chain.random_configurations(100, tgen)
    assert bool(chain.within_limits(q).all())
    assert bool((chain.clamp(q + 10.0) == chain.qlim[:, 1]).all())
    assert not bool(chain.within_limits(q + 10.0).any())
    g1 = chain.random_configurations(5, torch.Generator().manual_seed(7))
    g2 = chain.random_configurations(5, torch.Generator().manual_seed(7))
    torch.testing.assert_close(g1, g2)


def test_bad_input_raises_clear_errors():
    chain = paper_arm()
    with pytest.raises(ValueError, match="q"):
        chain.forward_kinematics(torch.zeros(2, 4, dtype=torch.float64))
    with pytest.raises(TypeError, match="q"):
        chain.forward_kinematics(torch.zeros(2, 5, dtype=torch.long))
    with pytest.raises(TypeError, match="q"):
        chain.link_frames(np.zeros((2, 5)))
    with pytest.raises(ValueError, match="links"):
        DHChain([])
    with pytest.raises(TypeError, match="links"):
        DHChain([DHLink(), "x"])
    with pytest.raises(ValueError, match="qlim"):
        DHLink(qlim=(1.0, -1.0))
    with pytest.raises(ValueError, match="alpha"):
        DHLink(alpha=float("nan"))
    with pytest.raises(ValueError, match="tool"):
        DHChain([DHLink()], tool=torch.zeros(4, 4))
    with pytest.raises(ValueError, match="base"):
        DHChain([DHLink()], base=torch.eye(3))
    with pytest.raises(ValueError, match="names"):
        chain.requires_grad_dh(names=("bogus",))


@settings(max_examples=40, deadline=None)
@given(
    shape=st.lists(st.integers(0, 3), min_size=0, max_size=3),
    width=st.integers(1, 7),
    value=st.floats(-1e3, 1e3, allow_nan=False),
)
def test_property_shapes_and_finite(shape, width, value):
    chain = paper_arm()
    q = torch.full((*shape, width), value, dtype=torch.float64)
    if width != 5:
        with pytest.raises(ValueError, match=r"q: expected \(\.\.\.,5\)"):
            chain.forward_kinematics(q)
        return
    T = chain.forward_kinematics(q)
    assert T.shape == (*shape, 4, 4) and bool(torch.isfinite(T).all())
    R = T[..., :3, :3]
    eye = torch.eye(3, dtype=torch.float64).expand_as(R)
    torch.testing.assert_close(R @ R.transpose(-1, -2), eye, rtol=0, atol=1e-9)


_link = st.builds(
    DHLink,
    a=st.floats(-1, 1),
    alpha=st.floats(-4, 4),
    d=st.floats(-1, 1),
    theta=st.floats(-4, 4),
    offset=st.floats(-4, 4),
    prismatic=st.booleans(),
    modified=st.booleans(),
)


@settings(max_examples=40, deadline=None)
@given(links=st.lists(_link, min_size=1, max_size=7), seed=st.integers(0, 2**31 - 1))
def test_property_random_tables_match_hand_multiplied_matrices(links, seed):
    chain = DHChain(links)
    q = chain.random_configurations(3, torch.Generator().manual_seed(seed))
    ref = numpy_dh(chain, q.numpy())
    np.testing.assert_allclose(chain.forward_kinematics(q).numpy(), ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(chain.link_frames(q)[:, -1].numpy(), ref, rtol=0, atol=1e-12)
    # the autograd (functional) path gives the same numbers as the in-place one
    T_grad = chain.forward_kinematics(q.clone().requires_grad_())
    assert T_grad.requires_grad
    np.testing.assert_allclose(T_grad.detach().numpy(), ref, rtol=0, atol=1e-12)
    F_grad = chain.link_frames(q.clone().requires_grad_())
    np.testing.assert_allclose(F_grad.detach().numpy(), chain.link_frames(q).numpy(), rtol=0, atol=1e-12)
    J = chain.jacobian(q[:1])
    torch.testing.assert_close(J, _autograd_jacobian(chain, q[:1]), rtol=0, atol=1e-9)


def test_a_chain_used_under_inference_mode_still_trains():
    # the memoised constants of an inference-mode call are inference tensors, which autograd cannot save
    chain = paper_arm()
    q = torch.zeros(4, 5, dtype=torch.float64)
    with torch.inference_mode():
        fk_inf = chain.forward_kinematics(q)
        chain.jacobian(q)
    qg = q.clone().requires_grad_(True)
    out = chain.forward_kinematics(qg)
    out.sum().backward()
    assert qg.grad is not None and torch.isfinite(qg.grad).all()
    chain.jacobian(qg).sum().backward()
    torch.testing.assert_close(out.detach(), fk_inf.clone())
    with torch.inference_mode():  # and back: both slots serve their own mode
        torch.testing.assert_close(chain.forward_kinematics(q), out.detach())
    # learnable parameters too (the cache is bypassed while they need a gradient)
    learn = paper_arm(learnable=True)
    with torch.inference_mode():
        learn.forward_kinematics(q)
    learn.forward_kinematics(q).sum().backward()
    assert learn.a.grad is not None


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_joints_are_refused(bad):
    chain = paper_arm()
    q = torch.zeros(3, 5, dtype=torch.float64)
    q[1, 2] = bad
    for f in (chain.forward_kinematics, chain.jacobian, chain.link_frames, chain.link_transforms,
              chain.within_limits, chain.clamp):  # fmt: skip
        with pytest.raises(ValueError, match="q"):
            f(q)
    z = torch.zeros(())
    for name in ("a", "alpha", "d", "theta"):
        args = {"a": z, "alpha": z, "d": z, "theta": z, name: torch.tensor(bad)}
        with pytest.raises(ValueError, match=name):
            dh_matrix(**args)
    with pytest.raises(TypeError, match="theta"):
        dh_matrix(z, z, z, 0.0)
    with pytest.raises(TypeError, match="alpha"):
        dh_matrix(z, z.double(), z, z)


def test_empty_batches():
    chain = paper_arm()
    q = torch.zeros(0, 5, dtype=torch.float64)
    assert chain.forward_kinematics(q).shape == (0, 4, 4)
    assert chain.jacobian(q).shape == (0, 6, 5)
    assert chain.link_frames(q).shape == (0, 6, 4, 4)
