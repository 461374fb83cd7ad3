"""The parties a scenario describes, built once for both runtimes.

The virtual-time runner, a scripted client and a browser console all build a
console's agent from the scenario: the same settings, behaviours, seeds, weights,
sequence starts and delay estimator, so a console behaves alike in all three. The
runner and the live server build the node (:func:`build_node`) and each arm's remote
site (:func:`build_remote`) here too.
"""

from __future__ import annotations

from typing import Any

from mmteleop.console.agent.agent import ConsoleAgent
from mmteleop.console.agent.intent import ScriptedIntent
from mmteleop.console.agent.settings import AgentSettings
from mmteleop.console.operators.behaviours import make_behaviour
from mmteleop.errors import ConfigError
from mmteleop.estimators import make_estimator
from mmteleop.method import ArbiterMode, ShareRoute
from mmteleop.robot_model.model import load_arm
from mmteleop.scenarios.schema.config import Scenario
from mmteleop.server.node import MediationNode, NodeConfig
from mmteleop.server.remote import RemoteSite

BEHAVIOUR_SLACK_S = 60.0  # [s] behaviours are drawn this far past the scenario's end


def agent_settings(sc: Scenario, console_id: str, *, journal: bool = False) -> AgentSettings:
    """The settings of ``console_id``'s agent (the scenario's method, per console)."""
    m, c = sc.method, sc.console(console_id)
    return AgentSettings(
        uses_method=c.uses_method,
        k_p=None if m.k_p == "auto" else float(m.k_p),
        command_period_s=m.command_period_s,
        chunk_s=m.chunk_s,
        primary_processing_s=m.primary_processing_s,
        probe_period_s=m.probe_period_s,
        share_route=ShareRoute(m.share_route),
        arbiter=ArbiterMode(m.arbiter),
        lease_s=m.lease_s,
        threshold=m.threshold,
        journal=journal,
        copies=sc.copies,
        sample_period_s=m.sample_period_s,
    )


def _estimator(sc: Scenario) -> Any:
    m = sc.method
    policy = str(m.estimator)
    return make_estimator(policy, m.window_s if policy != "running_max" else None)


def build_node(sc: Scenario, *, lease_s: float | None = None) -> MediationNode:
    """The mediation node of ``sc`` (``lease_s``: another permission lease [s])."""
    m = sc.method
    cfg = NodeConfig(
        lease_s=lease_s or m.lease_s,
        probe_period_s=m.probe_period_s,
        arbitrate_mm_ss=m.arbiter is ArbiterMode.NODE,  # PRIMARY: the system mode
        copies=sc.copies,
    )
    return MediationNode(
        sc.console_ids, sc.object_ids, sc.schedule(), cfg, estimator=_estimator(sc)
    )


def build_remote(
    sc: Scenario, object_id: str, *, q0: Any = None, t0: float = 0.0, audit: bool = False
) -> RemoteSite:
    """The remote site of arm ``object_id``: its plant from the scenario, starting at
    ``q0`` (default: the arm's home) at session time ``t0`` [s]; ``audit`` keeps the
    log of applied setpoints for the consistency oracle."""
    return RemoteSite(
        object_id,
        sc.plant_config(object_id),
        sc.console_ids,
        sample_period_s=sc.method.sample_period_s,
        q0=q0,
        t0=t0,
        audit=audit,
        copies=sc.copies,
    )


def agent_kwargs(sc: Scenario, console_id: str, *, journal: bool = False) -> dict[str, Any]:
    """Everything :class:`~mmteleop.console.agent.agent.ConsoleAgent` takes for ``console_id``, but
    the operator's intent."""
    if console_id not in sc.console_ids:
        raise ConfigError(f"unknown console {console_id!r}; consoles: {sc.console_ids}")
    return {
        "console_id": console_id,
        "consoles": sc.console_ids,
        "objects": {o.id: sc.plant_config(o.id) for o in sc.objects},
        "settings": agent_settings(sc, console_id, journal=journal),
        "weights": {k.id: k.weight for k in sc.consoles},
        "sequence_starts": sorted(t for st in sc.subtasks for t in st.starts),
        "sequence_period_s": sc.duration_s if sc.repeat else None,
        "estimator": _estimator(sc),
    }


def scripted_intent(sc: Scenario, console_id: str, behaviour: str | None = None) -> ScriptedIntent:
    """The scripted operator of ``console_id``: its behaviour (or ``behaviour``, then
    with default parameters) for every object, seeded per console."""
    c = sc.console(console_id)
    name = behaviour or str(c.behaviour)
    params = c.behaviour_params if behaviour in (None, str(c.behaviour)) else {}
    return ScriptedIntent(
        {
            o.id: make_behaviour(
                name,
                load_arm(sc.plant_config(o.id).arm),
                seed=sc.behaviour_seed(c.id),
                params=params,
                horizon_s=sc.duration_s + BEHAVIOUR_SLACK_S,
                repeat=sc.repeat,
            )
            for o in sc.objects
        }
    )


def build_agent(
    sc: Scenario, console_id: str, behaviour: str | None = None, *, journal: bool = False
) -> ConsoleAgent:
    """The scripted agent of ``console_id`` (``journal``: keep its command book's journal)."""
    kwargs = agent_kwargs(sc, console_id, journal=journal)
    return ConsoleAgent(intent=scripted_intent(sc, console_id, behaviour), **kwargs)
