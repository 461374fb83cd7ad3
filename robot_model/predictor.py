"""Accelerated prediction of an arm from measured states and a known setpoint schedule.

Theory of operation
-------------------
A console sees the arm's state measured at ``t_m`` (one downlink delay ago) and knows
a schedule of setpoints with their execution times (its own, and the fused / shared
ones it received). It must show the arm *as it is now* and plan ahead to ``t'_E``.

Two predictors roll the console's *nominal* model (same controller, nominal
parameters, no noise):

* :class:`ReferencePredictor` steps the 1 kHz plant itself (Pinocchio ABA) on the
  nominal model. It is the definition of "the nominal prediction" and the fallback.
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

Torque feasibility. The linear law holds while the controller torque stays inside
the effort limits and the joints inside their limits. Each segment's start (where
the acceleration jumps) is checked with Pinocchio RNEA; a prediction that crosses an
infeasible segment falls back to :class:`ReferencePredictor` and says so
(``Prediction.linear`` is False then).
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Iterable
from dataclasses import dataclass
from functools import cache

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from numba import njit

from mmteleop.errors import ConfigError
from robot_model import controller as ctl
from robot_model.dynamics import nominal_dynamics
from robot_model.executor import Executor
from robot_model.model import FloatArray, _frozen, load_arm
from robot_model.plant import ControllerState, Measurement, Plant, PlantConfig

_POW_TABLE = 4096  # ticks of A^n kept in the direct table


@dataclass(frozen=True)
class Prediction:
    """A predicted trajectory sampled at ``t``."""

    t: FloatArray  # [s] (n,)
    q: FloatArray  # [rad] (n, nq)
    dq: FloatArray  # [rad/s] (n, nq)
    linear: bool  # True: exact shortcut (torques and joints stayed inside limits)


class _Schedule:
    """Known setpoints ordered by execution tick, then by insertion (numpy-native).

    ``ticks``, ``goals`` and the sort keys live in arrays the kernel reads directly;
    an insertion or removal is one ``searchsorted`` plus a memmove.
    """

    def __init__(self, nq: int) -> None:
        self.ticks = np.zeros(0, dtype=np.int64)
        self.goals = np.zeros((0, nq))
        self._sort = np.zeros(0, dtype=np.int64)  # tick * 2**31 + insertion order
        self._keys: list[Hashable] = []
        self._where: dict[Hashable, int] = {}  # key -> sort value
        self._order = 0

    def add(self, key: Hashable, tick: int, q: FloatArray) -> int | None:
        if key in self._where:
            return None
        sv = tick * 2**31 + self._order
        self._order += 1
        pos = len(self._keys)
        if pos and sv < self._sort[-1]:
            pos = int(np.searchsorted(self._sort, sv))
        self.ticks = np.insert(self.ticks, pos, tick)
        self.goals = np.insert(self.goals, pos, q, axis=0)
        self._sort = np.insert(self._sort, pos, sv)
        self._keys.insert(pos, key)
        self._where[key] = sv
        return tick

    def extend(
        self, keys: list[Hashable], ticks: npt.NDArray[np.int64], goals: FloatArray
    ) -> int | None:
        """Append several new setpoints at once; returns the earliest tick added."""
        fresh = [i for i, k in enumerate(keys) if k not in self._where]
        if not fresh:
            return None
        t = ticks[fresh]
        if (len(self._keys) and t[0] < self.ticks[-1]) or np.any(np.diff(t) < 0):
            first = None
            for i in fresh:
                tick = self.add(keys[i], int(ticks[i]), goals[i])
                first = tick if first is None or (tick is not None and tick < first) else first
            return first
        sv = t * 2**31 + self._order + np.arange(len(fresh))
        self._order += len(fresh)
        self.ticks = np.concatenate([self.ticks, t])
        self.goals = np.concatenate([self.goals, goals[fresh]])
        self._sort = np.concatenate([self._sort, sv])
        for i, v in zip(fresh, sv.tolist(), strict=True):
            self._keys.append(keys[i])
            self._where[keys[i]] = v
        return int(t[0])

    def replace(self, old: Hashable, new: Hashable, tick: int, q: FloatArray) -> bool:
        """Swap setpoint ``old`` for ``new`` at the same tick in place (False if absent)."""
        sv = self._where.get(old)
        if sv is None or new in self._where or sv >> 31 != tick:
            return False
        pos = int(np.searchsorted(self._sort, sv))
        del self._where[old]
        self._where[new] = sv
        self._keys[pos] = new
        self.goals = self.goals.copy() if not self.goals.flags.writeable else self.goals
        self.goals[pos] = q
        return True

    def remove(self, key: Hashable) -> int | None:
        sv = self._where.pop(key, None)
        if sv is None:
            return None
        pos = int(np.searchsorted(self._sort, sv))
        tick = int(self.ticks[pos])
        self.ticks = np.delete(self.ticks, pos)
        self.goals = np.delete(self.goals, pos, axis=0)
        self._sort = np.delete(self._sort, pos)
        del self._keys[pos]
        return tick

    def prune_before(self, tick: int) -> None:
        """Forget setpoints that executed before ``tick`` (they can no longer matter)."""
        cut = int(np.searchsorted(self.ticks, tick, side="left"))
        if cut:
            for key in self._keys[:cut]:
                del self._where[key]
            del self._keys[:cut]
            self.ticks, self.goals, self._sort = (
                self.ticks[cut:],
                self.goals[cut:],
                self._sort[cut:],
            )

    def keys_after(self, tick: int) -> list[Hashable]:
        return self._keys[self.first_after(tick) :]

    def first_after(self, tick: int) -> int:
        """Index of the first setpoint with execution tick > ``tick``."""
        return int(np.searchsorted(self.ticks, tick, side="right"))

    def __len__(self) -> int:
        return len(self._keys)


@njit(cache=True)
def _anchor_kernel(
    seg_tick,
    seg_z,
    seg_r,
    seg_s,
    seg_goal,
    seg_ramp_end,
    seg_ramping,
    i,
    k,
    dt,
    q,
    dq,
    q_ref,
    dq_ref,
    q_goal,
    w,
    ramp_end,
    table,
    span,
    dev,
):  # pragma: no cover
    """Does the measured controller state match segment ``i`` at tick ``k``?

    If so, write the deviation ``z_measured - z_base(k)`` into ``dev`` and return True.
    """
    steps = k - seg_tick[i]
    nq = q.shape[0]
    for j in range(nq):
        r = seg_r[i, j] + seg_s[i, j] * (steps * dt)
        if abs(r - q_ref[j]) > 1e-9 or abs(seg_s[i, j] - dq_ref[j]) > 1e-9:
            return False
        if abs(seg_goal[i, j] - q_goal[j]) > 1e-12:
            return False
    if not (seg_ramp_end[i] == ramp_end or (not seg_ramping[i] and ramp_end <= k)):
        return False
    pw = _power(steps, table, span)
    for j in range(nq):
        z0, z1, z2 = seg_z[i, 0, j], seg_z[i, 1, j], seg_z[i, 2, j]
        zm = (q[j] - q_ref[j], dq[j] - dq_ref[j], w[j])
        for a in range(3):
            dev[a, j] = zm[a] - (pw[a, 0] * z0 + pw[a, 1] * z1 + pw[a, 2] * z2)
    return True


@njit(cache=True)
def _power(steps, table, span):  # pragma: no cover
    size = table.shape[0]
    hi, lo = steps // size, steps % size
    pw = table[lo].copy()
    tmp = np.empty((3, 3))
    for _ in range(hi):
        for a in range(3):
            for b in range(3):
                tmp[a, b] = span[a, 0] * pw[0, b] + span[a, 1] * pw[1, b] + span[a, 2] * pw[2, b]
        pw[:, :] = tmp
    return pw


@njit(cache=True)
def _eval_kernel(
    seg_tick, seg_z, seg_r, seg_s, i, k, dt, dev, dev_tick, table, span, q_out, dq_out
):  # pragma: no cover
    """Predicted q, dq at tick ``k`` in segment ``i``, plus the propagated deviation."""
    steps = k - seg_tick[i]
    pa = _power(steps, table, span)
    pd = _power(k - dev_tick, table, span)
    for j in range(q_out.shape[0]):
        z0, z1, z2 = seg_z[i, 0, j], seg_z[i, 1, j], seg_z[i, 2, j]
        d0, d1, d2 = dev[0, j], dev[1, j], dev[2, j]
        e = (
            pa[0, 0] * z0
            + pa[0, 1] * z1
            + pa[0, 2] * z2
            + pd[0, 0] * d0
            + pd[0, 1] * d1
            + pd[0, 2] * d2
        )
        ed = (
            pa[1, 0] * z0
            + pa[1, 1] * z1
            + pa[1, 2] * z2
            + pd[1, 0] * d0
            + pd[1, 1] * d1
            + pd[1, 2] * d2
        )
        q_out[j] = seg_r[i, j] + seg_s[i, j] * (steps * dt) + e
        dq_out[j] = seg_s[i, j] + ed


@cache
def _powers(gains: ctl.Gains, dt: float) -> _Powers:
    """The shared power table for one controller (built once per process)."""
    return _Powers(np.array(ctl.error_transition(gains, dt)))


class _Powers:
    """``A^n`` for any ``n >= 0``: a direct table, then powers of the table's span."""

    def __init__(self, a: FloatArray, size: int = _POW_TABLE) -> None:
        table = np.empty((size, 3, 3))
        table[0] = np.eye(3)
        filled = 1
        while filled < size:  # doubling: A^(filled + i) = A^filled @ A^i
            m = min(filled, size - filled)
            table[filled : filled + m] = table[filled - 1] @ a @ table[:m]
            filled += m
        table.setflags(write=False)
        self.table = table
        self.size = size
        self.span = a @ table[-1]  # A^size
        self._big: list[FloatArray] = [np.eye(3)]

    def __call__(self, n: int) -> FloatArray:
        if n < self.size:
            return self.table[n]
        hi, lo = divmod(n, self.size)
        while len(self._big) <= hi:
            self._big.append(self.span @ self._big[-1])
        return self._big[hi] @ self.table[lo]

    def many(self, n: npt.NDArray[np.int64]) -> FloatArray:
        if n.size and int(n.max()) < self.size:
            return self.table[n]
        return np.stack([self(int(k)) for k in n])


@njit(cache=True)
def _extend_kernel(
    tick,
    z,
    r,
    s,
    goal,
    ramp_end,
    ramping,
    n,
    next_sp,
    sched_ticks,
    sched_goals,
    vmax,
    period,
    dt,
    k_target,
    table,
    span,
):  # pragma: no cover  (numba; tested through FastPredictor)
    """Append segments from event to event until the next event is after ``k_target``.

    Returns ``(n, next_sp)``; stops early when the arrays are full.
    """
    nq = r.shape[1]
    size = table.shape[0]
    m = sched_ticks.shape[0]
    cap = tick.shape[0]
    pw = np.empty((3, 3))
    tmp = np.empty((3, 3))
    while n < cap:
        i = n - 1
        has_sp = next_sp < m
        t_sp = sched_ticks[next_sp] if has_sp else 0
        ev = -1
        if has_sp:
            ev = t_sp
        if ramping[i] and (ev < 0 or ramp_end[i] < ev):
            ev = ramp_end[i]
        if ev < 0 or ev > k_target:
            break
        steps = ev - tick[i]
        hi, lo = steps // size, steps % size
        pw[:, :] = table[lo]
        for _ in range(hi):
            for a in range(3):
                for b in range(3):
                    tmp[a, b] = (
                        span[a, 0] * pw[0, b] + span[a, 1] * pw[1, b] + span[a, 2] * pw[2, b]
                    )
            pw[:, :] = tmp
        for j in range(nq):
            z0, z1, z2 = z[i, 0, j], z[i, 1, j], z[i, 2, j]
            z[n, 0, j] = pw[0, 0] * z0 + pw[0, 1] * z1 + pw[0, 2] * z2
            z[n, 1, j] = pw[1, 0] * z0 + pw[1, 1] * z1 + pw[1, 2] * z2
            z[n, 2, j] = pw[2, 0] * z0 + pw[2, 1] * z1 + pw[2, 2] * z2
            r[n, j] = r[i, j] + s[i, j] * (steps * dt)
            s[n, j] = s[i, j]
            goal[n, j] = goal[i, j]
        tick[n] = ev
        ramp_end[n] = ramp_end[i]
        ramping[n] = ramping[i]
        if has_sp and t_sp == ev:
            while next_sp < m and sched_ticks[next_sp] == ev:
                need = 0.0
                for j in range(nq):
                    need = max(need, abs(sched_goals[next_sp, j] - r[n, j]) / vmax[j])
                n_r = max(period, math.ceil(need / dt - 1e-9))
                for j in range(nq):
                    s_new = (sched_goals[next_sp, j] - r[n, j]) / (n_r * dt)
                    z[n, 1, j] += s[n, j] - s_new
                    s[n, j] = s_new
                    goal[n, j] = sched_goals[next_sp, j]
                ramp_end[n] = ev + n_r
                ramping[n] = True
                next_sp += 1
        else:  # ramp end: the reference lands exactly on the goal
            for j in range(nq):
                z[n, 0, j] += r[n, j] - goal[n, j]
                z[n, 1, j] += s[n, j]
                r[n, j] = goal[n, j]
                s[n, j] = 0.0
            ramping[n] = False
        n += 1
    return n, next_sp


def _close(a: FloatArray, b: FloatArray, tol: float) -> bool:
    return bool(np.max(np.abs(a - b)) <= tol)


class _Segments:
    """Growable arrays of base segments (one row per reference event)."""

    def __init__(self, nq: int, cap: int = 1024) -> None:
        self.n = 0
        self.nq = nq
        self._alloc(cap)

    def _alloc(self, cap: int) -> None:
        nq = self.nq
        self.tick = np.zeros(cap, dtype=np.int64)
        self.z = np.zeros((cap, 3, nq))
        self.r = np.zeros((cap, nq))
        self.s = np.zeros((cap, nq))
        self.goal = np.zeros((cap, nq))
        self.ramp_end = np.zeros(cap, dtype=np.int64)
        self.ramping = np.zeros(cap, dtype=np.bool_)
        self.feasible = np.full(cap, -1, dtype=np.int8)  # -1 unchecked, 0 no, 1 yes

    _FIELDS = ("tick", "z", "r", "s", "goal", "ramp_end", "ramping", "feasible")

    def grow(self) -> None:
        old = {f: getattr(self, f) for f in self._FIELDS}
        self._alloc(2 * old["tick"].shape[0])
        for f, arr in old.items():
            getattr(self, f)[: self.n] = arr[: self.n]

    def drop_before(self, i: int) -> None:
        for f in self._FIELDS:
            arr = getattr(self, f)
            arr[: self.n - i] = arr[i : self.n].copy()
        self.n -= i

    def index(self, k: int) -> int:
        """Row of the segment containing tick ``k``."""
        return int(np.searchsorted(self.tick[: self.n], k, side="right")) - 1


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
        self.check_limits = check_limits
        self.nominal = nominal_dynamics(self.arm, gravity=config.gravity)
        self._data = self.nominal.model.createData()
        self._pow = _powers(config.gains, config.dt)
        self._gains = config.gains
        self._vmax = np.array(self.arm.limits.velocity)
        self.schedule = _Schedule(self.arm.nq)
        self._seg = _Segments(self.arm.nq)
        self._next_sp = 0
        self._dev_tick = 0
        self._dev: FloatArray = np.zeros((3, self.arm.nq))
        self._last: Measurement | None = None
        self.rebuilds = 0  # base rebuilds from a measurement (diagnostics)
        self.fallbacks = 0  # predictions that needed the reference rollout

    # -- inputs --------------------------------------------------------------
    def tick_of(self, t: float) -> int:
        return round(t / self.dt)

    @property
    def last_measurement(self) -> Measurement | None:
        return self._last

    def add_setpoint(self, key: Hashable, t_e: float, q: npt.ArrayLike) -> None:
        """A setpoint that will execute at ``t_e`` (duplicates by key are ignored)."""
        qa = self.arm.check_q(q, "setpoint")
        tick = int(np.ceil(t_e / self.dt - 1e-9))
        if self.schedule.add(key, tick, _frozen(qa)) is not None:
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
        """Several :meth:`replace_setpoint` at once (one invalidation)."""
        first: int | None = None
        for old, new, t_e, q in rows:
            qa = np.asarray(q, dtype=np.float64)
            if qa.shape != (self.arm.nq,) or not np.isfinite(qa).all():
                self.arm.check_q(qa, "setpoint")
            tick = int(np.ceil(t_e / self.dt - 1e-9))
            if not self.schedule.replace(old, new, tick, qa):
                self.schedule.remove(old)
                if self.schedule.add(new, tick, _frozen(qa)) is None:
                    continue
            first = tick if first is None else min(first, tick)
        if first is not None:
            self._invalidate(first)

    def replace_setpoint(self, old: Hashable, new: Hashable, t_e: float, q: npt.ArrayLike) -> None:
        """Replace setpoint ``old`` by ``new`` (e.g. own guess -> fused command), same tick."""
        qa = self.arm.check_q(q, "setpoint")
        tick = int(np.ceil(t_e / self.dt - 1e-9))
        if self.schedule.replace(old, new, tick, qa):
            self._invalidate(tick)
        else:
            self.remove_setpoint(old)
            self.add_setpoint(new, t_e, qa)

    def clear_after(self, t: float) -> int:
        """Forget every setpoint due after ``t`` (a permission ended); returns how many."""
        tick = int(np.ceil(t / self.dt - 1e-9))
        gone = self.schedule.keys_after(tick)
        for key in gone:
            self.schedule.remove(key)
        if gone:
            self._invalidate(tick + 1)
        return len(gone)

    def remove_setpoint(self, key: Hashable) -> None:
        """Forget a setpoint (rejected, or replaced by a fused one)."""
        tick = self.schedule.remove(key)
        if tick is not None:
            self._invalidate(tick)

    def update(self, m: Measurement) -> None:
        """Anchor on a new measured state (older-than-latest samples are ignored)."""
        if self._last is not None and m.t_m <= self._last.t_m:
            return
        self._last = m
        k = self.tick_of(m.t_m)
        seg = self._seg
        if seg.n and seg.tick[0] <= k:
            self._extend(k)
            i = seg.index(k)
            same = _anchor_kernel(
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
                return
        self._rebuild(m)

    # -- outputs -------------------------------------------------------------
    def state_at(self, t: float) -> tuple[FloatArray, FloatArray]:
        """Predicted ``(q, dq)`` at time ``t`` (>= the last measurement); linear shortcut."""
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
        q, dq = np.empty(self.arm.nq), np.empty(self.arm.nq)
        _eval_kernel(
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
        self._check(lo, hi + 1)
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
    def _z_of(self, m: Measurement) -> FloatArray:
        return np.stack([m.q - m.q_ref, m.dq - m.dq_ref, m.w])

    def _rebuild(self, m: Measurement) -> None:
        k = self.tick_of(m.t_m)
        self.schedule.prune_before(k - 1)
        seg = self._seg
        seg.n = 1
        ramp_end = self.tick_of(m.t_ramp_end)
        seg.tick[0] = k
        seg.z[0] = self._z_of(m)
        seg.r[0], seg.s[0], seg.goal[0] = m.q_ref, m.dq_ref, m.q_goal
        seg.ramp_end[0] = ramp_end
        seg.ramping[0] = ramp_end > k
        seg.feasible[0] = -1
        self._next_sp = self.schedule.first_after(k)
        self._dev = np.zeros((3, self.arm.nq))
        self._dev_tick = k
        self.rebuilds += 1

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
        nxt = int(sched.ticks[self._next_sp]) if self._next_sp < len(sched) else None
        due = [t for t in (nxt, seg.ramp_end[last] if seg.ramping[last] else None) if t is not None]
        if not due or min(due) > k_target:
            return  # no event before k_target: the last segment already covers it
        ticks, goals = sched.ticks, sched.goals
        while True:
            n0 = seg.n
            seg.n, self._next_sp = _extend_kernel(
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

    def _check(self, lo: int, hi: int) -> None:
        """Torque and joint-limit feasibility of segments ``lo..hi-1`` not yet checked."""
        seg = self._seg
        todo = lo + np.flatnonzero(seg.feasible[lo:hi] < 0)
        if not todo.size:
            return
        if not self.check_limits:
            seg.feasible[todo] = 1
            return
        g, lim, nom = self._gains, self.arm.limits, self.nominal
        z = seg.z[todo]
        q = seg.r[todo] + z[:, 0]
        v = seg.s[todo] + z[:, 1]
        a = -g.kp * z[:, 0] - g.kd * z[:, 1] + g.ki * z[:, 2]
        tau = np.empty_like(q)
        for i in range(todo.size):
            tau[i] = pin.rnea(nom.model, self._data, q[i], v[i], a[i])
        tau += nom.viscous * v + nom.coulomb * np.tanh(v / ctl.COULOMB_EPS)
        ok = (np.abs(tau) <= lim.effort).all(axis=1)
        ok &= ((q >= lim.lower) & (q <= lim.upper)).all(axis=1)
        seg.feasible[todo] = ok


class ReferencePredictor:
    """The 1 kHz nominal rollout: the plant itself, nominal parameters, no noise."""

    def __init__(self, config: PlantConfig) -> None:
        self.config = config.nominal()

    def plant_from(self, m: Measurement) -> Plant:
        """A noise-free nominal plant in the measured state."""
        cfg = self.config
        tick = round(m.t_m / cfg.dt)
        plant = Plant(cfg, m.q, tick0=tick)
        ctrl = ControllerState(tick, m.q_ref, m.dq_ref, m.q_goal, round(m.t_ramp_end / cfg.dt), m.w)
        plant.reset_state(m.q, m.dq, ctrl)
        return plant

    def predict(
        self, m: Measurement, schedule: list[tuple[float, FloatArray]], times: npt.ArrayLike
    ) -> Prediction:
        """Roll forward from ``m`` through the setpoints executing after ``t_m``."""
        plant = self.plant_from(m)
        ex = Executor(plant)
        for i, (t_e, q) in enumerate(schedule):
            if round(np.ceil(t_e / plant.dt - 1e-9)) > plant.tick:
                ex.submit_trusted(f"p{i}", "predictor", t_e, q)
        ts = np.atleast_1d(np.asarray(times, dtype=np.float64))
        order = np.argsort(ts)
        q_out = np.empty((ts.size, plant.arm.nq))
        dq_out = np.empty_like(q_out)
        for i in order:
            ex.advance_to(float(ts[i]))
            q_out[i], dq_out[i] = plant.q, plant.dq
        return Prediction(ts, q_out, dq_out, False)
