"""The remote site of one arm: who may command it, when setpoints run, what it sends."""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.messages import (
    Command,
    CommandSequence,
    DelayEcho,
    DelayProbe,
    ExecutionReport,
    ExecutionStatus,
    Permission,
    Rejection,
    RejectReason,
    StateSample,
)
from mmteleop.robot_model.plant import PlantConfig
from mmteleop.server.remote import RemoteSite

CONFIG = PlantConfig(gravity=False)
DT = CONFIG.dt


def make_site(consoles: tuple[str, ...] = ("c1", "c2")) -> RemoteSite:
    return RemoteSite("g1", CONFIG, consoles, sample_period_s=0.05, audit=True)


def home(site: RemoteSite) -> np.ndarray:
    return np.array(site.plant.q)


def sequence(
    origin: str,
    q: np.ndarray,
    t_es: list[float],
    *,
    seq_id: str = "s1",
    object_id: str = "g1",
) -> CommandSequence:
    commands = [Command(index=i, q=q.tolist(), t_e=t) for i, t in enumerate(t_es)]
    return CommandSequence(
        seq_id=seq_id, origin=origin, object_id=object_id, commands=commands, shared=False
    )


def permit(site: RemoteSite, consoles: list[str], now: float, serial: int) -> list:
    perm = Permission(object_id="g1", consoles=consoles, t_s=now, serial=serial)
    return site.handle(perm, "S", now)


def rejections(out: list) -> list[tuple[str, Rejection]]:
    return [(dst, m) for dst, m in out if isinstance(m, Rejection)]


def run_until(site: RemoteSite, t_end: float) -> list:
    """Every timer call from the site's next timer up to ``t_end``; all it sent."""
    out: list = []
    while site.next_timer() <= t_end + 1e-9:
        out += site.on_timer(site.next_timer())
    return out


def test_refuses_a_console_without_permission_and_says_why() -> None:
    """No permission: the whole sequence is refused to its sender, the arm untouched."""
    site = make_site()
    start = home(site)
    (dst, rej), *rest = rejections(site.handle(sequence("c1", start + 0.01, [0.5]), "c1", 0.0))
    assert not rest and dst == "c1"
    assert rej.reason is RejectReason.NO_PERMISSION and rej.index is None
    assert rej.rejected_by == "g1" and rej.seq_id == "s1" and "no permission" in rej.detail
    assert site.queued == 0
    run_until(site, 1.0)
    assert site.sample().q_goal == start.tolist()


def test_refuses_a_console_acting_for_another() -> None:
    """A permitted console may not send a sequence whose origin is someone else."""
    site = make_site()
    permit(site, ["c1", "c2"], 0.0, 1)
    out = site.handle(sequence("c2", home(site) + 0.01, [0.5]), "c1", 0.0)
    [(dst, rej)] = rejections(out)
    assert dst == "c1" and rej.reason is RejectReason.NO_PERMISSION
    assert "acts only for itself" in rej.detail
    assert site.queued == 0


def test_refuses_during_an_estop_until_reset() -> None:
    """A latched e-stop refuses every sequence, naming who latched it; reset clears it."""
    site = make_site()
    permit(site, ["c1"], 0.0, 1)
    site.estop("c2", 0.1)
    [(_, rej)] = rejections(site.handle(sequence("c1", home(site), [0.5]), "c1", 0.1))
    assert rej.reason is RejectReason.ESTOPPED and "c2" in rej.detail
    site.reset()
    assert rejections(site.handle(sequence("c1", home(site), [0.5]), "c1", 0.2)) == []
    assert site.queued == 1


def test_estop_drops_the_queue_and_tells_each_origin() -> None:
    site = make_site()
    permit(site, ["c1"], 0.0, 1)
    site.handle(sequence("c1", home(site) + 0.01, [1.0, 1.05]), "c1", 0.0)
    dropped = rejections(site.estop("op", 0.5))
    assert [(dst, r.reason, r.index) for dst, r in dropped] == [
        ("c1", RejectReason.ESTOPPED, 0),
        ("c1", RejectReason.ESTOPPED, 1),
    ]
    assert site.queued == 0


def test_accepts_and_executes_at_t_e() -> None:
    """An accepted setpoint is applied at the first plant tick at or after its t_e, and
    its origin hears when it was completed and stable (t'_E)."""
    site = make_site()
    permit(site, ["c1"], 0.0, 1)
    start = home(site)
    target = start + 0.01
    assert site.handle(sequence("c1", target, [0.5]), "c1", 0.0) == []
    assert site.queued == 1 and site.accepted == 1
    run_until(site, 0.45)
    assert site.sample().q_goal == start.tolist()
    assert site.audit is not None and site.audit.applied == []
    out = run_until(site, 3.0)
    [(tick, sp)] = site.audit.applied
    assert tick == round(0.5 / DT) and sp.seq_id == "s1" and sp.origin == "c1"
    assert site.sample().q_goal == target.tolist()
    assert site.sample().last_seq_id == "s1" and site.sample().last_index == 0
    [(dst, rep)] = [(d, m) for d, m in out if isinstance(m, ExecutionReport)]
    assert dst == "c1" and rep.status is ExecutionStatus.STABLE
    assert rep.t_r == 0.0 and rep.t_E == pytest.approx(0.5)
    assert rep.t_E_stable is not None and rep.t_E_stable > rep.t_E


def test_a_late_setpoint_is_refused_alone() -> None:
    """Only the setpoint that arrived after its t_e is refused (with its index and how
    late); the rest of its sequence runs."""
    site = make_site()
    permit(site, ["c1"], 0.0, 1)
    run_until(site, 1.0)
    out = site.handle(sequence("c1", home(site) + 0.01, [0.9, 1.5]), "c1", 1.0)
    [(dst, rej)] = rejections(out)
    assert dst == "c1" and rej.reason is RejectReason.LATE and rej.index == 0
    assert rej.late_by_s == pytest.approx(0.1)
    assert site.queued == 1


def test_drops_a_consoles_queue_when_its_permission_ends() -> None:
    """A permission without c1 drops c1's queued setpoints (c1 is told, the arm holds);
    the other console's stay."""
    site = make_site()
    permit(site, ["c1", "c2"], 0.0, 1)
    start = home(site)
    site.handle(sequence("c1", start + 0.01, [1.0, 1.05]), "c1", 0.0)
    site.handle(sequence("c2", start - 0.01, [2.0], seq_id="t1"), "c2", 0.0)
    out = permit(site, ["c2"], 0.2, 2)
    assert [(dst, r.reason, r.seq_id, r.index) for dst, r in rejections(out)] == [
        ("c1", RejectReason.NO_PERMISSION, "s1", 0),
        ("c1", RejectReason.NO_PERMISSION, "s1", 1),
    ]
    assert site.queued == 1
    run_until(site, 1.5)
    assert site.sample().q_goal == start.tolist()
    [(_, rej)] = rejections(site.handle(sequence("c1", home(site), [3.0]), "c1", 1.5))
    assert rej.reason is RejectReason.NO_PERMISSION


def test_an_older_permission_changes_nothing() -> None:
    """Permissions apply newest first by issue time, then serial: a stale one is ignored."""
    site = make_site()
    permit(site, ["c1"], 1.0, 5)
    assert permit(site, [], 0.5, 9) == []
    assert site.handle(sequence("c1", home(site), [2.0]), "c1", 1.0) == []
    assert site.queued == 1


def test_revoke_drops_only_that_consoles_setpoints() -> None:
    site = make_site()
    permit(site, ["c1", "c2"], 0.0, 1)
    site.handle(sequence("c1", home(site) + 0.01, [1.0]), "c1", 0.0)
    site.handle(sequence("c2", home(site) - 0.01, [2.0], seq_id="t1"), "c2", 0.0)
    [(dst, rej)] = rejections(site.revoke("c1", 0.1))
    assert dst == "c1" and rej.reason is RejectReason.NO_PERMISSION
    assert site.queued == 1
    assert rejections(site.revoke("c1", 0.2)) == []


def test_samples_every_sample_period_to_the_node_and_every_console() -> None:
    """One sample each period, the same one to the node and to every console."""
    site = make_site(("c1", "c2", "c3"))
    out = run_until(site, 0.5)
    samples = [(dst, m) for dst, m in out if isinstance(m, StateSample)]
    assert len(samples) == 11 * 4
    by_dst: dict[str, list[float]] = {}
    for dst, m in samples:
        by_dst.setdefault(dst, []).append(m.t_m)
    assert sorted(by_dst) == ["S", "c1", "c2", "c3"]
    for stamps in by_dst.values():
        np.testing.assert_allclose(stamps, 0.05 * np.arange(11), atol=1e-9)
    assert site.next_timer() == pytest.approx(0.55)


def test_a_late_timer_samples_once_and_keeps_the_grid() -> None:
    site = make_site(("c1",))
    site.on_timer(0.0)
    out = site.on_timer(0.17)
    assert [dst for dst, m in out if isinstance(m, StateSample)] == ["S", "c1"]
    assert site.next_timer() == pytest.approx(0.2)


def test_answers_delay_probes() -> None:
    site = make_site()
    probe = DelayProbe(sender="c1", receiver="g1", probe_id=3, t_send=0.4)
    [(dst, echo)] = site.handle(probe, "c1", 1.0)
    assert dst == "c1" and isinstance(echo, DelayEcho)
    assert echo.probe_id == 3 and echo.t_recv == 1.0
