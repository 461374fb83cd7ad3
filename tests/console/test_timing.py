"""The timing rules that run (mmteleop.console.agent.timing.Timing): Eqs. 12 and 23.

These are the only codes of Eqs. 12 and 23: the planner and the plan preview call
:meth:`Timing.lead`; docs/method.md, "Roles and execution times inside an MM/SS
group", says why an auxiliary's lead adds the bound of its own link to the primary.
"""

from __future__ import annotations

import pytest

from mmteleop.console.agent.agent import ConsoleAgent
from mmteleop.console.agent.settings import SM_K_P, AgentSettings
from mmteleop.console.operators.behaviours import make_behaviour
from mmteleop.messages import Group, GroupKind, GroupRoles, GroupTable
from mmteleop.robot_model.model import load_arm
from mmteleop.robot_model.plant import PlantConfig

# The paper's group 4 (Table 1/2): c1 primary, uplink 2.75 s, c1->c2 3 s, c1->c3 6 s.
G4_TAU_PU_S = 2.75
K_P = 3.0
TAU_T_S = K_P * G4_TAU_PU_S  # Eq. 21: 8.25 s
DT_P_S = 0.05  # the primary's processing time dt_p [s]


def agent(cid: str, **cfg: object) -> ConsoleAgent:
    return ConsoleAgent(
        cid,
        ["c1", "c2", "c3"],
        {"g1": PlantConfig(gravity=False)},
        make_behaviour("idle", load_arm("panda")),
        settings=AgentSettings(threshold="paper", **cfg),  # type: ignore[arg-type]
    )


def table(kind: GroupKind) -> GroupTable:
    consoles = ["c1", "c2", "c3"] if kind is GroupKind.MM_SS else ["c1"]
    g = Group(group_id="G1", group_kind=kind, consoles=consoles, objects=["g1"],
              primary="c1" if kind is GroupKind.MM_SS else None)  # fmt: skip
    return GroupTable(subtask_index=0, t_start=0.0, t_end=100.0, groups=[g])


def g4_roles() -> GroupRoles:
    return GroupRoles(group_id="G1", primary="c1", k_p=K_P, tau_T_s=TAU_T_S, t_s=0.0,
                      roles={"c1": "primary", "c2": "auxiliary", "c3": "auxiliary"})  # fmt: skip


def test_primary_sends_tau_T_before_t_e() -> None:
    """Eq. 23, primary: t_e = t_send + tau_T, so the lead is tau_T (no dt_p)."""
    p = agent("c1", primary_processing_s=DT_P_S)
    p.handle(table(GroupKind.MM_SS), "S", 0.1)
    assert p.timing.lead(TAU_T_S) == pytest.approx(TAU_T_S)


@pytest.mark.parametrize(("aux", "tau_py_s"), [("c2", 3.0), ("c3", 6.0)])
def test_auxiliary_tick_reaches_the_primary_by_its_send_time(aux: str, tau_py_s: float) -> None:
    """Eq. 23 as it runs: an auxiliary's lead is tau_T + dt_p + the bound of its link to
    the primary. Its tick is then at the primary (and processed) dt_p before the primary
    sends its own tick at t_e - tau_T, whatever k_p: in group 4 with k_p = 3, c3 (6 s
    away) would be tau_T - tau_p^u - tau_p^y = -0.5 s late under Eq. 23 read literally."""
    a = agent(aux, primary_processing_s=DT_P_S)
    a.handle(table(GroupKind.MM_SS), "S", 0.1)
    a.handle(g4_roles(), "c1", 1.0)
    a.links.matrix.observe_delay(aux, "c1", tau_py_s, 1.0)
    lead = a.timing.lead(TAU_T_S)
    assert lead == pytest.approx(TAU_T_S + DT_P_S + tau_py_s)
    t_e = 100.0
    at_primary = (t_e - lead) + tau_py_s + DT_P_S
    assert at_primary <= t_e - TAU_T_S + 1e-12


def test_auxiliary_without_a_bound_of_its_link_has_no_lead() -> None:
    """An auxiliary that cannot bound its link to the primary plans nothing yet."""
    a = agent("c2")
    a.handle(table(GroupKind.MM_SS), "S", 0.1)
    a.handle(g4_roles(), "c1", 1.0)
    assert a.timing.lead(TAU_T_S) is None


def test_mm_console_takes_the_primarys_tau_T() -> None:
    """Eqs. 21, 23: an MM/SS console uses the threshold the primary announced."""
    a = agent("c3")
    a.handle(table(GroupKind.MM_SS), "S", 0.1)
    assert a.timing.tau_T() is None
    a.handle(g4_roles(), "c1", 1.0)
    assert a.timing.tau_T() == pytest.approx(TAU_T_S)


@pytest.mark.parametrize("k_p", [None, 2.0])
def test_single_console_uses_eq_12_over_its_uplink(k_p: float | None) -> None:
    """Eq. 12: tau_T = k_p * tau_u (SM_K_P when k_p is automatic), at least the uplink
    estimate, and the lead of a single console is tau_T."""
    a = agent("c1") if k_p is None else agent("c1", k_p=k_p)
    a.handle(table(GroupKind.SM_SS), "S", 0.1)
    assert a.timing.tau_T("g1") is None  # the uplink is not measured yet
    a.links.matrix.observe_delay("c1", "g1", G4_TAU_PU_S, 1.0)
    tau_T = a.timing.tau_T("g1")
    assert tau_T == pytest.approx((k_p or SM_K_P) * G4_TAU_PU_S)
    assert tau_T is not None and tau_T >= G4_TAU_PU_S
    assert a.timing.lead(tau_T) == tau_T
