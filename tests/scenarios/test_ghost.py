"""The ghost on the paper's scenarios: consistent bookkeeping, errors at the paper's level.

Bounds come from the spec (the paper's level: every period's mean below 10 mdeg, peaks
below 2.5 deg, late commands below 1 %) or from the physics (the model-mismatch
bound of :mod:`mmteleop.robot_model.error_bound`), never from a run's output.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from mmteleop.console.rules.planning import ACCEL_MAX, SPEED_FRAC
from mmteleop.robot_model.error_bound import mismatch_error_bound
from mmteleop.robot_model.model import load_arm
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.scenarios.scoring.budget import Cause, RunAudit, audit_run
from mmteleop.scenarios.scoring.metrics import RunMetrics, compute_metrics
from mmteleop.scenarios.scoring.oracle import Fate
from mmteleop.scenarios.virtual.runner import VirtualRun

SHORT_S = 240.0  # each of the three sub-task windows lasts 80 s
PAPER = [f"paper/group{i}" for i in range(1, 8)]
ALL_SHARING = PAPER[:5]  # groups 1-5: every console uses the method (Table 1)
FLAT_MDEG = 10.0  # the paper's "1e-3 deg level" (every E_ma of Table 1 at R <= 1 is below)
PEAK_MDEG = 2500.0  # the paper's worst peak at R <= 1 is 2326 mdeg (group 1, c3)
LATE_SHARE = 0.01


@cache
def audited(name: str) -> tuple[VirtualRun, RunMetrics, RunAudit]:
    """Run a shipped scenario, audited, once per test session."""
    run = VirtualRun(load_scenario(resolve_scenario(name)), duration_s=SHORT_S, audit=True)
    trace = run.run().freeze()
    return run, compute_metrics(trace), audit_run(run, trace)


@pytest.mark.parametrize("name", PAPER)
def test_no_console_holds_a_wrong_command_before_it_runs(name: str) -> None:
    """The consistency oracle: every tick a console held as known before it ran is the
    tick the arm ran, and nobody held a command of a console that was not the primary."""
    _, _, audit = audited(name)
    for c in audit.consoles:
        assert c.fates.get(Fate.MISMATCH, 0) == 0, f"{c.console}: {c.fates}"
        assert c.fates.get(Fate.STALE, 0) == 0, f"{c.console}: {c.fates}"
        assert c.fates.get(Fate.MATCH, 0) > 500  # the oracle did check something


@pytest.mark.parametrize("name", ALL_SHARING)
def test_every_console_with_r_up_to_one_stays_at_the_papers_level(name: str) -> None:
    """Consoles with R <= 1: every period's mean |e| <= 10 mdeg, the peak <= 2.5 deg,
    at most 1 % of the commands late."""
    _, metrics, _ = audited(name)
    checked = 0
    for cm in metrics.consoles:
        if cm.r is None or cm.r > 1.0:
            continue
        checked += 1
        assert all(v is not None and v <= FLAT_MDEG for v in cm.e_ma_abs_mdeg), (
            f"{cm.console}: {cm.e_ma_abs_mdeg}"
        )
        assert cm.e_p_mdeg is not None and cm.e_p_mdeg <= PEAK_MDEG
        assert cm.late <= LATE_SHARE * cm.sent, f"{cm.console}: {cm.late} of {cm.sent} late"
    assert checked >= 2


@pytest.mark.parametrize("name", ALL_SHARING)
def test_where_every_command_is_known_the_error_is_the_model_mismatch(name: str) -> None:
    """Samples whose commands were all known (the budget's model row) stay inside the
    bound the model spread, the controller gains and the sensor noise allow."""
    run, _, audit = audited(name)
    cfg = run.scenario.plant_config(run.scenario.object_ids[0])
    arm = load_arm(cfg.arm)
    bound = mismatch_error_bound(
        cfg, speed=SPEED_FRAC * np.asarray(arm.limits.velocity), accel=ACCEL_MAX
    )
    for c in audit.consoles:
        model = c.budget[list(Cause).index(Cause.MODEL)]
        assert model.samples > 0
        assert model.peak_mdeg is not None and model.peak_mdeg <= bound.mean_mdeg, (
            f"{c.console}: {model.peak_mdeg:.1f} mdeg > bound {bound.mean_mdeg:.1f}"
        )


def test_the_budget_adds_up_to_the_mean_error() -> None:
    """The error budget's contributions sum to each console's mean |E|."""
    _, metrics, audit = audited("paper/group7")
    for c in audit.consoles:
        total = sum(r.contribution_mdeg for r in c.budget)
        mean = metrics.console(c.console).e_abs_mdeg
        assert mean is not None and total == pytest.approx(mean, rel=1e-9)
        assert sum(r.samples for r in c.budget) == metrics.console(c.console).n_samples


def test_a_non_sharing_primarys_commands_are_unknown_ticks_for_the_others() -> None:
    """Group 7: while c2 (not sharing) is primary, the others do not know what runs:
    the budget puts their error on unknown ticks; c2 itself stays at the paper's level."""
    _, _, audit = audited("paper/group7")
    for cid in ("c1", "c3"):
        c = audit.console(cid)
        unknown = c.budget[list(Cause).index(Cause.UNKNOWN)]
        assert unknown.contribution_mdeg > 0.9 * (c.e_abs_mdeg or 0.0)
    c2 = audit.console("c2")
    assert c2.e_abs_mdeg is not None and c2.e_abs_mdeg <= FLAT_MDEG
