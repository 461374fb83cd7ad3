"""The remote site over any arm: the MuJoCo engine, the model check, a real arm's seam.

The seam's proof (docs/real_arm.md): the same site driven through an arm in another
process, behind a socket on 127.0.0.1, whose clock runs with its own offset and
jitter, sends exactly what the site sends with the arm in process -- the device's
stamps mapped to the common time base through the estimated offset.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mmteleop.messages import (
    Command,
    CommandSequence,
    ExecutionReport,
    Permission,
    StateSample,
)
from mmteleop.robot_model.joint_check import JointTable, ModelMismatchError
from mmteleop.robot_model.mujoco_plant import MujocoPlant
from mmteleop.robot_model.plant import Plant, PlantConfig, PlantEngine
from mmteleop.server.remote import RemoteSite
from tests.server.socket_arm import SocketArm

MUJOCO = PlantConfig(gravity=False, engine=PlantEngine.MUJOCO, seed=5)


def drive(site: RemoteSite, t_end: float = 2.0) -> list:
    """Permit c1, send a 0.05 rad move in 20 setpoints, run the site's timers to t_end."""
    out = site.handle(Permission(object_id="g1", consoles=["c1"], t_s=0.0, serial=1), "S", 0.0)
    home = np.array(site.plant.arm.home)
    cmds = [
        Command(index=i, q=(home + 0.0025 * (i + 1)).tolist(), t_e=0.3 + 0.05 * i)
        for i in range(20)
    ]
    seq = CommandSequence(seq_id="s1", origin="c1", object_id="g1", commands=cmds, shared=False)
    out += site.handle(seq, "c1", 0.0)
    while site.next_timer() <= t_end + 1e-9:
        out += site.on_timer(site.next_timer())
    return out


def test_a_mujoco_site_runs_setpoints_at_t_e_and_reports_them_stable() -> None:
    """``plant = "mujoco"``: the site builds a MuJoCo arm, runs each setpoint at its t_e
    (t_E within one step) and reports the last one completed and stable; the samples
    carry the 50 ms grid's stamps."""
    site = RemoteSite("g1", MUJOCO, ["c1"], sample_period_s=0.05, audit=True)
    assert isinstance(site.plant, MujocoPlant)
    out = drive(site)
    assert site.audit is not None and len(site.audit.applied) == 20
    for tick, sp in site.audit.applied:
        assert sp.t_e - 1e-9 <= tick * MUJOCO.dt < sp.t_e + MUJOCO.dt
    (rep,) = [m for _, m in out if isinstance(m, ExecutionReport)]
    assert rep.index == 19 and rep.t_E == pytest.approx(0.3 + 0.05 * 19)
    assert rep.t_E < rep.t_E_stable <= 2.0
    stamps = [m.t_m for dst, m in out if isinstance(m, StateSample) and dst == "S"]
    assert stamps == pytest.approx([0.05 * k for k in range(41)])


def test_same_seed_gives_the_same_mujoco_site() -> None:
    """Two MuJoCo sites with one seed send the same messages, bit for bit."""
    a = drive(RemoteSite("g1", MUJOCO, ["c1"]))
    b = drive(RemoteSite("g1", MUJOCO, ["c1"]))
    assert [(d, m.model_dump()) for d, m in a] == [(d, m.model_dump()) for d, m in b]


class _RenamedJoints(Plant):
    """A plant whose device reports other joint names (a driver for another arm)."""

    def joint_table(self) -> JointTable:
        t = super().joint_table()
        names = (*t.names[:2], "wrist_pitch", *t.names[3:])
        return JointTable(names, t.lower, t.upper, t.effort)


def test_the_site_refuses_an_arm_that_does_not_match_the_consoles_model() -> None:
    """An arm passed in whose joints are not the console's model's is refused at
    construction, naming the joints."""
    with pytest.raises(ModelMismatchError, match=r"the arm of g1.*panda_joint3.*wrist_pitch"):
        RemoteSite("g1", PlantConfig(), ["c1"], plant=_RenamedJoints(PlantConfig()))


@pytest.mark.parametrize("engine", list(PlantEngine))
def test_a_site_through_a_socket_arm_on_its_own_clock_sends_what_an_in_process_arm_sends(
    engine: PlantEngine,
) -> None:
    """The same plant in another process behind a socket, its clock 1234.567 s ahead with
    0.2 ms of jitter per stamp: the adapter's offset estimate is within the jitter of the
    truth (a lock-step exchange has no round trip, so only the jitter is left), every
    stamp maps back to its tick (offset error + jitter < dt / 2), and the site sends the
    same samples, stability reports and stamps as with the arm in process."""
    cfg = replace(MUJOCO, engine=engine)
    offset, jitter = 1234.567, 2e-4
    arm = SocketArm(cfg, offset_s=offset, jitter_s=jitter, clock_seed=9)
    try:
        remote = RemoteSite("g1", cfg, ["c1"], plant=arm, audit=True)
        out_remote = drive(remote)
        est = arm.clock.estimate()
        assert abs(est.offset_s - offset) <= jitter
        assert arm.clock.total_exchanges > 40
    finally:
        arm.close()
    local = RemoteSite("g1", cfg, ["c1"], audit=True)
    out_local = drive(local)
    assert [(d, m.model_dump()) for d, m in out_remote] == [
        (d, m.model_dump()) for d, m in out_local
    ]
    assert remote.audit is not None and local.audit is not None
    assert [t for t, _ in remote.audit.applied] == [t for t, _ in local.audit.applied]
