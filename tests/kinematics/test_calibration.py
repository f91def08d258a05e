import dataclasses
import math
from pathlib import Path

import pytest
import torch

from dkpos.config import load_config
from dkpos.kinematics import ArmConfig, paper_arm
from dkpos.kinematics.calibration import calibrate_dh

DEG = math.pi / 180
CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _perturbed_arm():
    true = paper_arm()
    with torch.no_grad():  # a few mm and a few tenths of a degree
        true.a += torch.tensor([2e-3, -3e-3, 4e-3, 1e-3, -2e-3], dtype=torch.float64)
        true.alpha += torch.tensor([0.3, -0.2, 0.25, -0.3, 0.2], dtype=torch.float64) * DEG
        true.d += torch.tensor([3e-3, 0.0, 0.0, 0.0, -2e-3], dtype=torch.float64)
        true.offset += torch.tensor([0.2, -0.3, 0.25, 0.3, -0.2], dtype=torch.float64) * DEG
    return true


def test_calibration_recovers_perturbed_dh_parameters():
    true = _perturbed_arm()
    q = true.random_configurations(60, torch.Generator().manual_seed(0))
    observed = true.forward_kinematics(q)
    nominal = paper_arm()
    before = (nominal.forward_kinematics(q)[:, :3, 3] - observed[:, :3, 3]).norm(dim=-1).max()
    assert before > 3e-3  # the perturbation matters (millimetres at the tool)
    # d2..d4 sit on parallel axes: only their sum is identifiable, so they stay fixed
    mask = {"d": torch.tensor([True, False, False, False, True])}
    res = calibrate_dh(nominal, q, observed, mask=mask)
    assert res.position_rms < 1e-7 and res.rotation_rms < 1e-6
    for name in ("a", "alpha", "d", "offset"):
        err = (getattr(nominal, name) - getattr(true, name)).detach().abs().max()
        assert err < 1e-6, (name, float(err))
    # held-out configurations are predicted as well
    q_test = true.random_configurations(50, torch.Generator().manual_seed(1))
    err = (nominal.forward_kinematics(q_test) - true.forward_kinematics(q_test)).abs().max()
    assert err < 1e-6
    assert res.history[-1] < res.history[0]


def test_calibration_bad_input():
    chain = paper_arm()
    q = torch.zeros(4, 5, dtype=torch.float64)
    with pytest.raises(ValueError, match="observed"):
        calibrate_dh(chain, q, torch.zeros(3, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match="names"):
        calibrate_dh(chain, q, torch.zeros(4, 3, dtype=torch.float64), names=("r1",))
    with pytest.raises(ValueError, match="mask"):
        calibrate_dh(chain, q, torch.zeros(4, 3, dtype=torch.float64), names=("a",), mask={"d": torch.ones(5)})
    with pytest.raises(ValueError, match="q"):
        calibrate_dh(chain, torch.zeros(4, 6, dtype=torch.float64), torch.zeros(4, 3, dtype=torch.float64))


def test_arm_yaml_mirrors_dataclass_and_builds_the_arm():
    cfg = load_config(ArmConfig, CONFIGS / "pipeline.yaml", section="arm")
    assert dataclasses.asdict(cfg) == dataclasses.asdict(ArmConfig())
    longer = load_config(ArmConfig, CONFIGS / "pipeline.yaml", ["arm_length_m=0.5"], section="arm")
    chain = paper_arm(longer)
    assert float(chain.a[1]) == 0.5 and float(chain.d[0]) == 0.076 and float(chain.d[4]) == 0.15
    torch.testing.assert_close(chain.qlim[2], torch.tensor([-150.0, 150.0], dtype=torch.float64) * DEG)
    with pytest.raises(ValueError, match="wrist_length_m"):
        paper_arm(ArmConfig(wrist_length_m=-1.0))
