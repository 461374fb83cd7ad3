"""The virtual-time runtime: determinism, grouping in action, the paper's effects."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from mmteleop.console.rules.planning import ACCEL_MAX, SPEED_FRAC
from mmteleop.messages import Command, CommandSequence, Rejection, RejectReason
from mmteleop.robot_model.error_bound import mismatch_error_bound
from mmteleop.robot_model.model import load_arm
from mmteleop.scenarios.schema.config import builtin_scenarios, load_scenario, resolve_scenario
from mmteleop.scenarios.scoring.metrics import RunMetrics, compute_metrics
from mmteleop.scenarios.virtual.runner import VirtualRun


@cache
def finished(name: str, duration_s: float) -> tuple[VirtualRun, RunMetrics]:
    """Run a shipped scenario once per test session."""
    run = VirtualRun(load_scenario(resolve_scenario(name)), duration_s=duration_s)
    trace = run.run()
    return run, compute_metrics(trace.freeze())


def test_same_seed_gives_identical_event_logs() -> None:
    """Two runs of one scenario and seed deliver the same messages at the same times."""
    sc = load_scenario(resolve_scenario("fig2_mmms"))
    logs = []
    for _ in range(2):
        run = VirtualRun(sc, duration_s=12.0, event_log=True)
        run.run()
        assert run.log is not None
        logs.append(run.log)
    assert len(logs[0]) > 1000
    assert logs[0] == logs[1]


def test_other_seed_changes_the_run() -> None:
    """A different seed draws different link delays."""
    sc = load_scenario(resolve_scenario("fig2_mmms"))
    a = VirtualRun(sc, duration_s=5.0, event_log=True, seed=1)
    b = VirtualRun(sc, duration_s=5.0, event_log=True, seed=2)
    a.run()
    b.run()
    assert a.log != b.log


def test_fig2_consoles_operate_only_what_they_were_granted() -> None:
    """Each arm accepts commands only from its group's holder, sub-task by sub-task."""
    run, _ = finished("fig2_mmms", 60.0)
    t_switch = run.scenario.subtasks[1].t_start
    spans = {g: r.accepted_from for g, r in run.remotes.items()}
    assert set(spans["g1"]) == {"c1"}
    assert set(spans["g2"]) == {"c1", "c4"}  # g2 passes from c1 to c4 at the switch
    assert spans["g2"]["c1"][1] < t_switch + 1.0 and spans["g2"]["c4"][0] >= t_switch
    assert set(spans["g3"]) == {"c2", "c3"}  # MM/SS: only the primary's fused stream
    assert spans["g3"]["c2"][1] < t_switch + 1.0 and spans["g3"]["c3"][0] >= t_switch
    assert set(spans["g4"]) == {"c4"}


def test_command_from_a_console_without_permission_is_refused_with_reason() -> None:
    """c4 commanding c1's arm gets a NO_PERMISSION rejection; the arm is unaffected."""
    run, _ = finished("fig2_mmms", 60.0)
    g1 = run.remotes["g1"]
    now = run.events.now
    g1.on_timer(now)  # bring the arm to `now` first
    pending = len(g1.executor.pending)
    q = g1.plant.q.tolist()
    rogue = CommandSequence(
        seq_id="rogue",
        origin="c4",
        object_id="g1",
        shared=False,
        commands=[Command(index=0, q=q, t_e=now + 5.0)],
    )
    ((dst, rej),) = g1.handle(rogue, "c4", now)
    assert dst == "c4" and isinstance(rej, Rejection)
    assert rej.reason is RejectReason.NO_PERMISSION
    assert "c4 has no permission for g1" in rej.detail
    assert len(g1.executor.pending) == pending


def test_acting_for_another_console_is_refused() -> None:
    """A sequence whose origin is not its sender is refused."""
    run, _ = finished("fig2_mmms", 60.0)
    g4 = run.remotes["g4"]
    now = run.events.now
    seq = CommandSequence(
        seq_id="x",
        origin="c4",
        object_id="g4",
        shared=False,
        commands=[Command(index=0, q=g4.plant.q.tolist(), t_e=now + 5.0)],
    )
    ((_, rej),) = g4.handle(seq, "c1", now)
    assert isinstance(rej, Rejection)
    assert rej.reason is RejectReason.NO_PERMISSION and "acts only for itself" in rej.detail


def test_execution_times_follow_eq_12() -> None:
    """An SM console's setpoints are due tau_T = k_p * tau_u after their planned send time."""
    run, _ = finished("fig2_mmms", 60.0)
    c4 = run.consoles["c4"]
    tau_T = c4.tau_T("g4")
    tau_u = c4.delays.get("c4", "g4")
    assert tau_T is not None and tau_u is not None
    assert tau_T == pytest.approx(1.5 * tau_u)  # k_p = 1.5: it covers the uplink estimate


def test_primary_rotates_at_subtask_boundaries() -> None:
    """Group 4 hands the primary c1 -> c2 -> c3; each primary's stream reaches the arm."""
    run, metrics = finished("paper/group4", 240.0)
    spans = run.remotes["g1"].accepted_from
    assert set(spans) == {"c1", "c2", "c3"}
    assert spans["c1"][0] < spans["c2"][0] < spans["c3"][0]
    assert [p.primary for p in metrics_periods(metrics)] == ["c1", "c2", "c3"]


def metrics_periods(metrics: RunMetrics) -> list:
    return list(metrics.periods)


def model_bound_mdeg(run: VirtualRun) -> float:
    """The bound of ``|e|`` (mean over joints) when every command is known: the model
    mismatch of the run's arm under the planner's speed and acceleration bounds, plus
    the sensor noise (:func:`~mmteleop.robot_model.error_bound.mismatch_error_bound`)."""
    cfg = run.scenario.plant_config(run.scenario.object_ids[0])
    speed = SPEED_FRAC * np.asarray(load_arm(cfg.arm).limits.velocity)
    return mismatch_error_bound(cfg, speed=speed, accel=ACCEL_MAX).mean_mdeg


def test_group4_errors_stay_at_the_papers_level_far_below_the_baselines() -> None:
    """With every console sharing, each console's mean error stays at the paper's level
    (< 10 mdeg, its peak < 2.5 deg) and far below the naive and no-sharing baselines.

    The physics allows far less than the spec's 2.5 deg peak: every console shares, so
    every command that runs reaches every console before it executes (Eq. 23's lead),
    and the ghost's error is then only what the nominal model gets wrong plus the sensor
    noise. Its peak stays inside the model-mismatch bound (``mismatch_error_bound``,
    ``||g||_1 * sup|d|`` over the states the planner's motion can reach; about 0.1 deg
    for the default 5 % mass / 30 % friction spread), a 25-fold tighter bound."""
    run, metrics = finished("paper/group4", 240.0)
    bound = model_bound_mdeg(run)
    assert bound < 2500.0 / 10  # the bound is the tighter one by far
    for c in metrics.consoles:
        assert c.e_abs_mdeg is not None and c.naive_e_abs_mdeg is not None
        assert c.noshare_e_abs_mdeg is not None
        assert c.e_abs_mdeg < 10.0 and c.e_p_mdeg is not None and c.e_p_mdeg < 2500.0
        assert c.e_p_mdeg <= bound, f"{c.console}: E_p {c.e_p_mdeg:.1f} > {bound:.1f} mdeg"
        assert c.e_abs_mdeg < c.naive_e_abs_mdeg / 20 and c.e_abs_mdeg < c.noshare_e_abs_mdeg / 20
        assert c.fused + c.sent > 0


def test_group6_non_sharing_primary_disturbs_the_sharing_consoles() -> None:
    """While c3 (not using the method) is primary, c1's and c2's errors rise beyond what
    the model mismatch can cause: before, with sharing primaries c1 and c2, every
    command is known and each period's mean error stays inside the model-mismatch bound
    (``mismatch_error_bound``); in c3's period the commands c1 and c2 do not know take
    their mean error above it. c3 knows its own commands throughout and stays inside."""
    run, metrics = finished("paper/group6", 300.0)
    assert [p.primary for p in metrics_periods(metrics)] == ["c1", "c2", "c3"]
    bound = model_bound_mdeg(run)
    for cid in ("c1", "c2"):
        e_ma = metrics.console(cid).e_ma_abs_mdeg
        assert e_ma[0] is not None and e_ma[1] is not None and e_ma[2] is not None
        assert e_ma[0] <= bound and e_ma[1] <= bound, f"{cid}: {e_ma} vs {bound:.1f}"
        assert e_ma[2] > bound, f"{cid}: {e_ma} vs {bound:.1f}"
    c3 = metrics.console("c3")
    assert c3.e_p_mdeg is not None and c3.e_p_mdeg <= bound


@pytest.mark.parametrize("name", sorted(builtin_scenarios()))
def test_every_shipped_scenario_runs(name: str) -> None:
    """Each scenario file runs a few virtual seconds without error."""
    run = VirtualRun(load_scenario(builtin_scenarios()[name]), duration_s=8.0)
    trace = run.run().freeze()
    assert trace.n_samples > 10
    assert run.stats.events > 100
    assert np.isfinite(trace.q_true_rad[trace.objects[0]]).all()


def test_primary_arbitration_runs_the_group_without_the_node() -> None:
    """MM/SS system mode (Eqs. 25-27): the primary grants and tells the arm; the node does not."""
    from mmteleop.scenarios.schema.config import parse_scenario

    sc = load_scenario(resolve_scenario("paper/group1"))
    data = sc.model_dump(mode="json")
    data["method"]["arbiter"] = "primary"
    run = VirtualRun(parse_scenario(data), duration_s=120.0)
    trace = run.run()
    assert not [e for e in run.node.log if e[1] == "grant"]  # the node granted nothing
    spans = run.remotes["g1"].accepted_from
    assert set(spans) == {"c1", "c2", "c3"}  # each primary in turn commanded the arm
    assert run.consoles["c1"].counts.fused > 0
    metrics = compute_metrics(trace.freeze())
    assert all(c.e_abs_mdeg is not None for c in metrics.consoles)


def test_primary_arbitration_needs_a_single_shared_object() -> None:
    """arbiter = 'primary' on a multi-arm scenario is refused with the reason."""
    from mmteleop.errors import ConfigError
    from mmteleop.scenarios.schema.config import parse_scenario

    data = load_scenario(resolve_scenario("fig2_mmms")).model_dump(mode="json")
    data["method"]["arbiter"] = "primary"
    with pytest.raises(ConfigError, match="MM/SS system mode"):
        VirtualRun(parse_scenario(data))


def test_sm_console_releases_when_its_sequence_is_complete_and_stable() -> None:
    """The release: the operator at rest releases after t'_E, and asks again later."""
    from mmteleop.scenarios.schema.config import parse_scenario

    data = {
        "name": "sm-release",
        "duration_s": 60.0,
        "seed": 1,
        "objects": [{"id": "g1", "arm": "panda"}],
        "consoles": [
            {
                "id": "c1",
                "behaviour": "waypoints",
                "behaviour_params": {"amplitude_rad": 0.2, "dwell_s": 30.0},
            }
        ],
        "links": {"default": {"base_s": 0.5}},
        "subtasks": [{"t_start": 0.0, "t_end": 60.0, "needs": {"c1": ["g1"]}}],
    }
    run = VirtualRun(parse_scenario(data))
    run.run()
    events = [(e, d) for _, e, d in run.node.log if e in ("grant", "released")]
    assert events[:3] == [("grant", "c1 G1"), ("released", "c1 G1 released"), ("grant", "c1 G1")]
    assert run.consoles["c1"].releases == 1
