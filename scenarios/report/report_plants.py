"""The report's plant-engine section: every paper group with the arm in MuJoCo beside Pinocchio.

The Pinocchio plant integrates a seeded perturbation of the console's own model with
the console's own kernels, so its ghost error measures that perturbation alone. The
MuJoCo plant (docs/real_arm.md) integrates the same true parameters in an independent
engine, with dry friction, soft joint limits and contacts. :func:`plant_jobs` makes
one audited MuJoCo run per paper run (same seed, delays, operators; only
``plant = "mujoco"`` differs); :func:`plant_rows` puts each console's error and the
error budget's model-mismatch term (``scenarios/scoring/budget.py``) of both engines side by
side, each with its bound (``robot_model/error_bound.py``); :func:`plants_markdown`
renders them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import cache

import numpy as np

from mmteleop.console.rules.planning import ACCEL_MAX, SPEED_FRAC
from mmteleop.robot_model.error_bound import mismatch_error_bound
from mmteleop.robot_model.model import load_arm
from mmteleop.robot_model.plant import PlantConfig, PlantEngine
from mmteleop.scenarios.report.jobs import RunJob, RunOutcome
from mmteleop.scenarios.report.report_md_tables import md_cell, md_table
from mmteleop.scenarios.report.report_tables import Row, paper_label
from mmteleop.scenarios.schema.config import Scenario, parse_scenario
from mmteleop.scenarios.scoring.budget import Cause

__all__ = ["mujoco_label", "on_engine", "plant_jobs", "plant_rows", "plants_markdown"]


def mujoco_label(group: int) -> str:
    """Label of group ``group`` run with its arm in MuJoCo."""
    return f"mujoco/group{group}"


def on_engine(sc: Scenario, engine: PlantEngine) -> Scenario:
    """The same scenario with every arm on ``engine``."""
    data = sc.model_dump(mode="json")
    for obj in data["objects"]:
        obj["plant"] = engine.value
    return parse_scenario(data, f"{sc.name} ({engine.value})")


def plant_jobs(paper: Mapping[int, Scenario]) -> list[RunJob]:
    """One audited MuJoCo run per paper run (``paper``: group -> its scenario as run)."""
    return [
        RunJob(
            mujoco_label(g),
            on_engine(sc, PlantEngine.MUJOCO),
            params={"plant_of": g, "plant": PlantEngine.MUJOCO.value},
            audit=True,
        )
        for g, sc in paper.items()
    ]


@cache
def _bound_mdeg(config: PlantConfig) -> float:
    arm = load_arm(config.arm)
    speed = SPEED_FRAC * np.asarray(arm.limits.velocity)
    return mismatch_error_bound(config, speed=speed, accel=ACCEL_MAX).mean_mdeg


def plant_rows(outcomes: Mapping[str, RunOutcome], paper: Mapping[int, Scenario]) -> list[Row]:
    """Per console of every group run on both engines: |E|, E_p, the model term and its
    bound, wall time, for the Pinocchio plant then the MuJoCo plant."""
    rows: list[Row] = []
    model = list(Cause).index(Cause.MODEL)
    for g, sc in paper.items():
        pin_out, mj_out = outcomes.get(paper_label(g)), outcomes.get(mujoco_label(g))
        if pin_out is None or mj_out is None or pin_out.audit is None or mj_out.audit is None:
            continue
        obj = sc.object_ids[0]
        bounds = {e: _bound_mdeg(on_engine(sc, e).plant_config(obj)) for e in PlantEngine}
        for cm in pin_out.metrics.consoles:
            row: Row = {"group": g, "console": cm.console}
            for e, out in ((PlantEngine.PINOCCHIO, pin_out), (PlantEngine.MUJOCO, mj_out)):
                m = out.metrics.console(cm.console)
                term = out.audit.console(cm.console).budget[model] if out.audit else None
                row[f"E_abs_{e.value}_mdeg"] = m.e_abs_mdeg
                row[f"E_p_{e.value}_mdeg"] = m.e_p_mdeg
                row[f"model_{e.value}_mdeg"] = term.contribution_mdeg if term else None
                row[f"model_share_{e.value}"] = term.share if term else None
                row[f"model_peak_{e.value}_mdeg"] = term.peak_mdeg if term else None
                row[f"model_bound_{e.value}_mdeg"] = bounds[e]
                row[f"late_{e.value}"] = m.late
                row[f"wall_{e.value}_s"] = out.wall_s
            rows.append(row)
    return rows


def plants_markdown(rows: Sequence[Row], duration_s: float) -> str:
    """The plant-engine table of ``report.md``."""
    head = [
        "group",
        "console",
        "|E| pin / mj",
        "E_p pin / mj",
        "model term pin / mj",
        "model peak pin / mj",
        "bound pin / mj",
        "late pin / mj",
        "wall s pin / mj",
    ]
    body = []

    def pair(r: Row, key: str, digits: int = 2) -> str:
        a, b = (r[key.format(e.value)] for e in PlantEngine)
        return f"{md_cell(a, digits)} / {md_cell(b, digits)}"

    for r in rows:
        body.append(
            [
                str(r["group"]),
                r["console"],
                pair(r, "E_abs_{}_mdeg"),
                pair(r, "E_p_{}_mdeg", 1),
                pair(r, "model_{}_mdeg", 3),
                pair(r, "model_peak_{}_mdeg", 1),
                pair(r, "model_bound_{}_mdeg", 0),
                pair(r, "late_{}", 0),
                pair(r, "wall_{}_s", 1),
            ]
        )
    return (
        f"Every paper group run twice, {duration_s:g} s each (same seed, delays and "
        "operators): the arm on the Pinocchio plant (*pin*, a seeded perturbation of the "
        "console's own model, integrated by the console's own kernels) and in MuJoCo (*mj*: "
        "the same true parameters in an independent engine with dry friction, soft joint "
        "limits and contacts; docs/real_arm.md). *Model term*: the error budget's "
        "model-mismatch + noise contribution to |E| (mdeg; samples whose commands were all "
        "known); *bound*: its bound from the mismatch, the controller gains and the noise "
        "(`robot_model/error_bound.py`; MuJoCo's bound takes its dry friction as anything up "
        "to the true Coulomb level). *Wall s*: the run's simulation time.\n\n"
        + md_table(head, body)
    )
