"""A scenario chooses each arm's engine (``plant = "mujoco"``); the ghost over a MuJoCo arm.

Bounds come from the physics (robot_model/error_bound.py), never from a run's output.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from mmteleop.console.rules.planning import ACCEL_MAX, SPEED_FRAC
from mmteleop.errors import ConfigError
from mmteleop.robot_model.error_bound import mismatch_error_bound
from mmteleop.robot_model.model import load_arm
from mmteleop.robot_model.mujoco_plant import MujocoPlant
from mmteleop.robot_model.plant import Plant, PlantEngine
from mmteleop.scenarios.schema.config import Scenario, builtin_scenarios, parse_scenario
from mmteleop.scenarios.scoring.budget import Cause, audit_run
from mmteleop.scenarios.scoring.metrics import compute_metrics
from mmteleop.scenarios.scoring.oracle import Fate
from mmteleop.scenarios.virtual.runner import VirtualRun

SHORT_S = 120.0  # three 40 s sub-task windows


def group1(plant: str | None) -> Scenario:
    with builtin_scenarios()["paper/group1"].open("rb") as f:
        data = tomllib.load(f)
    if plant is not None:
        data["objects"][0]["plant"] = plant
    return parse_scenario(data, "group1.toml")


def test_the_default_engine_is_pinocchio_and_a_bad_one_is_named() -> None:
    """Without ``plant`` the arm is the Pinocchio plant; ``plant = "mujoco"`` builds MuJoCo's;
    anything else is refused with the key path, the valid names and the bad value."""
    assert group1(None).plant_config("g1").engine is PlantEngine.PINOCCHIO
    assert group1("mujoco").plant_config("g1").engine is PlantEngine.MUJOCO
    with pytest.raises(
        ConfigError, match=r"objects\[0\]\.plant.*'pinocchio' or 'mujoco'.*'bullet'"
    ):
        group1("bullet")
    run = VirtualRun(group1("mujoco"), duration_s=1.0)
    assert isinstance(run.remotes["g1"].plant, MujocoPlant)
    assert isinstance(VirtualRun(group1(None), duration_s=1.0).remotes["g1"].plant, Plant)


def test_on_a_mujoco_arm_the_known_command_error_stays_inside_the_mismatch_bound() -> None:
    """Paper group 1, shortened, with the arm in MuJoCo. The consistency oracle still
    finds no console holding a wrong command, and every sample whose commands were all
    known (the budget's model row) stays inside the bound of the ghost's error: the
    closed loop's peak-to-peak gain ||g||_1 (the on-board PID's discrete error dynamics,
    Kp, Kd, Ki at 1 ms) times the largest disturbance the nominal model leaves over the
    states the planner reaches -- the seeded mass/CoM/inertia/armature/viscous
    mismatch (rigid-body part through M_t^-1) plus MuJoCo's dry friction against the
    nominal smoothed Coulomb law (|M_t^-1| max(c_n, c_t) per joint: a sticking joint's
    friction can be anything up to c_t) -- plus the sensor noise (4 sigma of 2e-5 rad,
    1e-3 rad/s) as the error dynamics decay it (robot_model/error_bound.py)."""
    run = VirtualRun(group1("mujoco"), duration_s=SHORT_S, audit=True)
    trace = run.run().freeze()
    metrics, audit = compute_metrics(trace), audit_run(run, trace)
    cfg = run.scenario.plant_config("g1")
    arm = load_arm(cfg.arm)
    bound = mismatch_error_bound(
        cfg, speed=SPEED_FRAC * np.asarray(arm.limits.velocity), accel=ACCEL_MAX
    )
    for c in audit.consoles:
        assert c.fates.get(Fate.MISMATCH, 0) == 0, f"{c.console}: {c.fates}"
        model = c.budget[list(Cause).index(Cause.MODEL)]
        assert model.samples > 0.9 * metrics.console(c.console).n_samples
        assert model.peak_mdeg is not None and model.peak_mdeg <= bound.mean_mdeg, (
            f"{c.console}: {model.peak_mdeg:.1f} mdeg > bound {bound.mean_mdeg:.1f}"
        )


def test_a_mujoco_arm_going_unstable_ends_simulate_with_a_named_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``mmteleop simulate`` over a MuJoCo arm whose simulation blows up at its first
    setpoint (joint speeds beyond MuJoCo's 1e10 limit): one error line naming the
    scenario and MuJoCo's complaint, exit code 1, no traceback."""
    from typer.testing import CliRunner

    from mmteleop.cli.main import app

    apply = MujocoPlant.apply_setpoint

    def blow_up(self: MujocoPlant, goal: object) -> int:
        tick = apply(self, goal)  # type: ignore[arg-type]
        self.mj_data.qvel[:] = 1e11
        return tick

    monkeypatch.setattr(MujocoPlant, "apply_setpoint", blow_up)
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to MUJOCO_LOG.TXT here
    path = tmp_path / "g1_mujoco.toml"
    text = builtin_scenarios()["paper/group1"].read_text()
    path.write_text(text.replace("[[objects]]\n", '[[objects]]\nplant = "mujoco"\n', 1))
    res = CliRunner().invoke(app, ["simulate", str(path), "--duration", "30",
                                   "--out", str(tmp_path / "out")])  # fmt: skip
    assert res.exit_code == 1, res.output
    assert "error:" in res.output and "unstable simulation before t =" in res.output
    assert "Traceback" not in res.output
