"""Accelerated prediction of an arm from measured states and a known setpoint schedule.

Theory of operation
-------------------
A console sees the arm's state measured at ``t_m`` (one downlink delay ago) and knows
a schedule of setpoints with their execution times (its own, and the fused / shared
ones it received). It must show the arm *as it is now* and plan ahead to ``t'_E``.

Two predictors roll the console's *nominal* model (same controller, nominal
parameters, no noise):

* :class:`~mmteleop.robot_model.reference.ReferencePredictor` steps the 1 kHz plant itself on
  the nominal model. It is the definition of "the nominal prediction" and the fallback.
* :class:`FastPredictor` uses the fact that the controller's inverse-dynamics law
  cancels the nominal dynamics exactly: in error coordinates
  ``z = [q - r, dq - s, w]`` every joint follows ``z_{k+1} = A z_k`` between
  reference events (setpoint applications, ramp ends), and at an event only ``dq - s``
  jumps by the change of slope. So the nominal 1 kHz rollout is reproduced by
  jumping from event to event with precomputed powers ``A^n`` (one 3x3 product per
  event instead of ``n`` ABA steps), to round-off.

Keeping "predicted now" current. The trajectory is stored as a *base* (segments from
the last rebuild) plus a *deviation* ``D`` at the last measurement. Two trajectories
under the same reference differ by an error that obeys the same ``A`` across events,
so a new measurement at ``t_m`` whose controller state matches the base's reference
costs O(1): ``D = z_measured - z_base(t_m)`` and ``pred(t) = base(t) + A^(t - t_m) D``.
Only when the measured reference disagrees with the schedule (a command the console
did not know) or a setpoint is added before the last measurement is the base rebuilt
from the measurement. Segments are built lazily, up to the latest time asked for.

Torque feasibility. The linear law holds while the controller torque and the joints
stay inside their limits (:mod:`mmteleop.robot_model.feasibility` checks each segment); a
prediction that crosses an infeasible segment falls back to the reference rollout
and says so (``Prediction.linear`` is False then).
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable

import numpy as np
import numpy.typing as npt

from mmteleop.checks import FloatArray, readonly
from mmteleop.errors import ConfigError
from mmteleop.robot_model.dynamics import nominal_dynamics
from mmteleop.robot_model.feasibility import Feasibility
from mmteleop.robot_model.model import load_arm
from mmteleop.robot_model.plant import Measurement, PlantConfig
from mmteleop.robot_model.predictor_data import Schedule, Segments, powers_for
from mmteleop.robot_model.predictor_kernels import anchor_kernel, eval_kernel, extend_kernel
from mmteleop.robot_model.reference import Prediction, ReferencePredictor

__all__ = ["FastPredictor"]

PRUNE_AT = 256  # a schedule this long drops the setpoints before the measurement (once
# at least half that many can go, so the copy is rare)


class FastPredictor:
    """Event-to-event prediction of the nominal closed loop, updated per measurement.

    Args:
        config: the arm's configuration; only its nominal side is used.
        check_limits: check torque/joint feasibility of each new segment (RNEA);
            off for cheap shadow predictors that only score baselines.
    """

    def __init__(self, config: PlantConfig, *, check_limits: bool = True) -> None:
        self.config = config
        self.arm = load_arm(config.arm)
        self.dt = config.dt
        self.nominal = nominal_dynamics(self.arm, gravity=config.gravity)
        self._feasibility = Feasibility(
            self.arm, self.nominal, config.gains, check_limits=check_limits
        )
        self._pow = powers_for(config.gains, config.dt)
        self._vmax = np.array(self.arm.limits.velocity)
        self.schedule = Schedule(self.arm.nq)
        self._seg = Segments(self.arm.nq)
        self._next_sp = 0
        self._dev_tick = 0
        self._dev: FloatArray = np.zeros((3, self.arm.nq))
        self._last: Measurement | None = None  # the measurement anchored on
        self._pending: Measurement | None = None  # a newer one, anchored when next needed
        self._rebuilds = 0
        self.fallbacks = 0  # predictions that needed the reference rollout

    # -- inputs --------------------------------------------------------------
    def tick_of(self, t: float) -> int:
        return round(t / self.dt)

    @property
    def last_measurement(self) -> Measurement | None:
        """The newest measurement given to :meth:`update`."""
        return self._pending if self._pending is not None else self._last

    @property
    def rebuilds(self) -> int:
        """Base rebuilds from a measurement so far (diagnostics)."""
        self._flush()
        return self._rebuilds

    def add_setpoint(self, key: Hashable, t_e: float, q: npt.ArrayLike) -> None:
        """A setpoint that will execute at ``t_e`` (duplicates by key are ignored)."""
        self._flush()
        qa = self.arm.check_q(q, "setpoint")
        tick = int(np.ceil(t_e / self.dt - 1e-9))
        if self.schedule.add(key, tick, readonly(qa)) is not None:
            self._invalidate(tick)

    def add_setpoints(self, items: Iterable[tuple[Hashable, float, npt.ArrayLike]]) -> None:
        """Several setpoints ``(key, t_e, q)`` at once (one invalidation)."""
        rows = list(items)
        if rows:
            goals = np.array([np.asarray(r[2], dtype=np.float64) for r in rows])
            self.add_setpoint_array([r[0] for r in rows], np.array([r[1] for r in rows]), goals)

    def add_setpoint_array(
        self, keys: list[Hashable], t_e: npt.ArrayLike, goals: npt.ArrayLike
    ) -> None:
        """Setpoints as arrays: ``keys`` (n), ``t_e`` (n,) [s], ``goals`` (n, nq) [rad]."""
        self._flush()
        goals = np.asarray(goals, dtype=np.float64)
        if goals.ndim != 2 or goals.shape[1] != self.arm.nq or not np.isfinite(goals).all():
            for q in goals if goals.ndim == 2 else [goals]:
                self.arm.check_q(q, "setpoint")  # raises with the offending vector
        ticks = np.ceil(np.asarray(t_e, dtype=np.float64) / self.dt - 1e-9).astype(np.int64)
        first = self.schedule.extend(keys, ticks, goals)
        if first is not None:
            self._invalidate(first)

    def replace_setpoints(
        self, rows: Iterable[tuple[Hashable, Hashable, float, npt.ArrayLike]]
    ) -> None:
        """Several :meth:`replace_setpoint` at once (one invalidation; see
        :meth:`~mmteleop.robot_model.predictor_data.Schedule.replace_or_move`)."""
        self._flush()
        batch = list(rows)
        if not batch:
            return
        try:
            qs = np.array([r[3] for r in batch], dtype=np.float64)
        except ValueError:
            qs = np.empty(0)  # ragged: checked one by one below
        if qs.shape != (len(batch), self.arm.nq) or not np.isfinite(qs).all():
            for r in batch:
                self.arm.check_q(r[3], "setpoint")  # raises, naming the bad vector
        tick_arr = np.ceil(np.array([r[2] for r in batch], dtype=np.float64) / self.dt - 1e-9)
        first = self.schedule.replace_or_move(
            [r[0] for r in batch], [r[1] for r in batch], tick_arr.astype(np.int64).tolist(), qs
        )
        if first is not None:
            self._invalidate(first)

    def replace_setpoint(self, old: Hashable, new: Hashable, t_e: float, q: npt.ArrayLike) -> None:
        """Replace setpoint ``old`` by ``new`` (e.g. own guess -> fused command), same tick."""
        self._flush()
        qa = self.arm.check_q(q, "setpoint")
        tick = int(np.ceil(t_e / self.dt - 1e-9))
        if self.schedule.replace(old, new, tick, qa):
            self._invalidate(tick)
        else:
            self.remove_setpoint(old)
            self.add_setpoint(new, t_e, qa)

    def clear_after(self, t: float) -> int:
        """Forget every setpoint due after ``t`` (a permission ended); returns how many."""
        self._flush()
        tick = int(np.ceil(t / self.dt - 1e-9))
        gone = self.schedule.keys_after(tick)
        for key in gone:
            self.schedule.remove(key)
        if gone:
            self._invalidate(tick + 1)
        return len(gone)

    def remove_setpoint(self, key: Hashable) -> None:
        """Forget a setpoint (rejected, or replaced by a fused one)."""
        self._flush()
        tick = self.schedule.remove(key)
        if tick is not None:
            self._invalidate(tick)

    def remove_setpoints(self, keys: Iterable[Hashable]) -> None:
        """Forget several setpoints at once (unknown keys are ignored; one invalidation)."""
        self._flush()
        gone = self.schedule.remove_many(keys)
        if gone:
            self._invalidate(min(gone))

    def update(self, m: Measurement) -> None:
        """Anchor on a new measured state (older-than-latest samples are ignored).

        Lazily: the newest measurement is anchored on when the predictor is next asked
        or changed. What it predicts depends only on the newest measurement and the
        known setpoints, so a run of samples between two questions costs one anchoring.
        """
        newest = self.last_measurement
        if newest is not None and m.t_m <= newest.t_m:
            return
        self._pending = m

    def _flush(self) -> None:
        m = self._pending
        if m is not None:
            self._pending = None
            self._anchor(m)

    def _anchor(self, m: Measurement) -> None:
        if self._last is not None and m.t_m <= self._last.t_m:
            return
        self._last = m
        k = self.tick_of(m.t_m)
        seg = self._seg
        if seg.n and seg.tick[0] <= k:
            self._extend(k)
            i = seg.index(k)
            same = anchor_kernel(
                seg.tick,
                seg.z,
                seg.r,
                seg.s,
                seg.goal,
                seg.ramp_end,
                seg.ramping,
                i,
                k,
                self.dt,
                m.q,
                m.dq,
                m.q_ref,
                m.dq_ref,
                m.q_goal,
                m.w,
                self.tick_of(m.t_ramp_end),
                self._pow.table,
                self._pow.span,
                self._dev,
            )
            if same:
                self._dev_tick = k
                if i > 256:  # older segments can never be asked for again
                    seg.drop_before(i)
                sched = self.schedule
                if sched.ticks.shape[0] > PRUNE_AT and sched.ticks[PRUNE_AT // 2] < k - 1:
                    # Setpoints folded into segments before the measurement can never
                    # matter again (as in _rebuild); the next one's index shifts.
                    self._next_sp -= self.schedule.prune_before(k - 1)
                return
        self._rebuild(m)

    # -- outputs -------------------------------------------------------------
    def state_at(self, t: float) -> tuple[FloatArray, FloatArray]:
        """Predicted ``(q, dq)`` at time ``t`` (>= the last measurement); linear shortcut."""
        self._flush()
        if self._last is None:
            raise ConfigError("no measured state yet: call update() first")
        k = round(t / self.dt)
        if k < self._dev_tick:
            raise ConfigError(
                f"cannot predict at t={t:.3f} s, before the last measurement "
                f"t_m={self._dev_tick * self.dt:.3f} s"
            )
        self._extend(k)
        seg = self._seg
        out = np.empty((2, self.arm.nq))
        q, dq = out[0], out[1]
        eval_kernel(
            seg.tick,
            seg.z,
            seg.r,
            seg.s,
            seg.index(k),
            k,
            self.dt,
            self._dev,
            self._dev_tick,
            self._pow.table,
            self._pow.span,
            q,
            dq,
        )
        return q, dq

    def predict(self, times: npt.ArrayLike, *, fallback: bool = False) -> Prediction:
        """Predicted states at ``times`` (each >= the last measurement time).

        When a segment on the way saturates the torque or leaves the joint limits the
        linear shortcut is approximate (``Prediction.linear`` False); with
        ``fallback`` the 1 kHz reference rollout is used instead.
        """
        self._flush()
        if self._last is None:
            raise ConfigError("no measured state yet: call update() first")
        ts = np.atleast_1d(np.asarray(times, dtype=np.float64))
        ticks = np.rint(ts / self.dt).astype(np.int64)
        if ticks.size and int(ticks.min()) < self._dev_tick:
            raise ConfigError(
                f"cannot predict at t={ts.min():.3f} s, before the last measurement "
                f"t_m={self._dev_tick * self.dt:.3f} s"
            )
        k_max = int(ticks.max()) if ticks.size else self._dev_tick
        self._extend(k_max)
        seg = self._seg
        lo, hi = seg.index(self._dev_tick), seg.index(k_max)
        self._feasibility.check(seg, lo, hi + 1)
        linear = bool((seg.feasible[lo : hi + 1] == 1).all())
        if not linear and fallback:
            self.fallbacks += 1
            ref = ReferencePredictor(self.config)
            items = list(
                zip((self.schedule.ticks * self.dt).tolist(), self.schedule.goals, strict=True)
            )
            return ref.predict(self._last, items, ts)
        idx = np.searchsorted(seg.tick[: seg.n], ticks, side="right") - 1
        steps = ticks - seg.tick[idx]
        z = np.einsum("nij,njk->nik", self._pow.many(steps), seg.z[idx])
        z += np.einsum("nij,jk->nik", self._pow.many(ticks - self._dev_tick), self._dev)
        s0 = seg.s[idx]
        q = seg.r[idx] + s0 * (steps * self.dt)[:, None] + z[:, 0, :]
        dq = s0 + z[:, 1, :]
        return Prediction(ts, q, dq, linear)

    def trajectory(self, t0: float, t1: float, step_s: float = 0.05) -> Prediction:
        """Predicted states from ``t0`` to ``t1`` every ``step_s``."""
        if step_s <= 0 or t1 < t0:
            raise ConfigError(f"need t1 >= t0 and step_s > 0, got {t0}, {t1}, {step_s}")
        n = int(np.floor((t1 - t0) / step_s + 1e-9)) + 1
        return self.predict(t0 + step_s * np.arange(n))

    def last_setpoint_time(self) -> float | None:
        """[s] execution time of the latest known setpoint."""
        return float(self.schedule.ticks[-1]) * self.dt if len(self.schedule) else None

    # -- internals -----------------------------------------------------------
    @staticmethod
    def _z_into(z: FloatArray, m: Measurement) -> None:
        """The deviation state of ``m`` (q - q_ref, dq - dq_ref, w) into the (3, nq) ``z``."""
        np.subtract(m.q, m.q_ref, out=z[0])
        np.subtract(m.dq, m.dq_ref, out=z[1])
        z[2] = m.w

    def _rebuild(self, m: Measurement) -> None:
        k = self.tick_of(m.t_m)
        self.schedule.prune_before(k - 1)
        seg = self._seg
        seg.n = 1
        ramp_end = self.tick_of(m.t_ramp_end)
        seg.tick[0] = k
        self._z_into(seg.z[0], m)
        seg.r[0], seg.s[0], seg.goal[0] = m.q_ref, m.dq_ref, m.q_goal
        seg.ramp_end[0] = ramp_end
        seg.ramping[0] = ramp_end > k
        seg.feasible[0] = -1
        self._next_sp = self.schedule.first_after(k)
        self._dev = np.zeros((3, self.arm.nq))
        self._dev_tick = k
        self._rebuilds += 1

    def _invalidate(self, tick: int) -> None:
        seg = self._seg
        if not seg.n or self._last is None:
            return
        if tick <= self._dev_tick:
            # The last measurement already shows whatever ran before it.
            self._rebuild(self._last)
            return
        seg.n = seg.index(tick - 1) + 1
        self._next_sp = self.schedule.first_after(int(seg.tick[seg.n - 1]))

    def _extend(self, k_target: int) -> None:
        """Build segments until the one containing ``k_target`` is known."""
        seg = self._seg
        last = seg.n - 1
        sched = self.schedule
        ticks, goals = sched.ticks, sched.goals
        sp = self._next_sp
        if not (
            (sp < ticks.shape[0] and ticks[sp] <= k_target)
            or (seg.ramping[last] and seg.ramp_end[last] <= k_target)
        ):
            return  # no event before k_target: the last segment already covers it
        while True:
            n0 = seg.n
            seg.n, self._next_sp = extend_kernel(
                seg.tick,
                seg.z,
                seg.r,
                seg.s,
                seg.goal,
                seg.ramp_end,
                seg.ramping,
                seg.n,
                self._next_sp,
                ticks,
                goals,
                self._vmax,
                self.config.period_ticks,
                self.dt,
                k_target,
                self._pow.table,
                self._pow.span,
            )
            seg.feasible[n0 : seg.n] = -1
            if seg.n < seg.tick.shape[0]:
                return
            seg.grow()
