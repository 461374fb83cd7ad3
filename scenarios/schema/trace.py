"""The recorded run of a scenario: what the runner saw, kept for scoring.

Theory of operation
-------------------
The virtual-time runner owns a :class:`Trace` and appends to it while it runs:

- one row per sample time on a fixed grid (:meth:`Trace.add_sample`): the true
  joint angles of every object (ground truth, used only to score) and, per
  console, a :class:`ConsoleSample`: the object it predicts, its predicted-now
  angles ``q_hat`` and two baselines, ``q_naive`` (the last measured state the
  console has received) and ``q_noshare`` (a shadow predictor that knows only the
  console's own commands);
- the delays each console measured (:meth:`Trace.add_delay`);
- counters (:meth:`Trace.add_count`) and the sub-task periods
  (:meth:`Trace.set_periods`).

Appends are cheap (Python lists) and validated before anything is stored, so a
refused append leaves the trace unchanged. :meth:`Trace.freeze` turns the lists
into a :class:`~mmteleop.scenarios.schema.trace_frozen.FrozenTrace` of read-only numpy arrays with
the derived error traces (:mod:`mmteleop.scenarios.schema.trace_frozen`).
"""

from __future__ import annotations

import itertools
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mmteleop.checks import FloatArray, finite, freeze
from mmteleop.errors import ConfigError
from mmteleop.scenarios.schema.trace_frozen import (
    COUNTER_NAMES,
    GRID_TOLERANCE_S,
    NO_OBJECT,
    SIGNALS,
    FrozenTrace,
    Period,
    freeze_trace,
)

__all__ = ["ConsoleSample", "Trace"]


def _delay(value: object, name: str) -> float:
    out = finite(value, name)
    if out < 0.0:
        raise ConfigError(f"{name} must be a delay >= 0 s, got {value!r}")
    return out


def _vector(value: object, name: str) -> FloatArray | None:
    if value is None:
        return None
    if type(value) is np.ndarray and value.dtype == np.float64:
        arr = value.copy()  # the runner's predictions: one copy, no conversion
    else:
        try:
            arr = np.array(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{name} must be a joint vector of numbers, got {value!r}") from exc
    if arr.ndim != 1 or arr.size == 0:
        raise ConfigError(f"{name} must be a non-empty 1-D joint vector, got shape {arr.shape}")
    if not all(map(math.isfinite, arr.tolist())):  # (a joint vector: numpy's reductions
        raise ConfigError(f"{name} must be finite, got {arr!r}")  # cost more than it)
    return freeze(arr)


def _ids(values: Sequence[str], what: str) -> tuple[str, ...]:
    if isinstance(values, str):
        raise ConfigError(f"{what} must be a sequence of ids, got the string {values!r}")
    ids = tuple(values)
    if not ids:
        raise ConfigError(f"{what} must not be empty")
    bad = [v for v in ids if not isinstance(v, str) or not v]
    if bad:
        raise ConfigError(f"{what} must be non-empty strings, got {bad!r}")
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{what} must be unique, got {list(ids)!r}")
    return ids


@dataclass(frozen=True)
class ConsoleSample:
    """One console's view at one sample time (runner -> trace).

    Arrays are copied and made read-only. A sample without ``object_id`` carries
    no vectors; any vector may be ``None`` (no prediction / baseline yet).

    Attributes:
        object_id: The object the console predicts, ``None`` if none.
        q_hat: Its prediction of that object's joint angles now, ``(nq,)`` [rad].
        q_naive: Naive baseline: the last measured state it has received [rad].
        q_noshare: No-sharing baseline: a shadow predictor fed only the console's
            own commands [rad].
    """

    object_id: str | None = None
    q_hat: FloatArray | None = None
    q_naive: FloatArray | None = None
    q_noshare: FloatArray | None = None

    def __post_init__(self) -> None:
        put = object.__setattr__
        for name in SIGNALS:
            value = getattr(self, name)
            if value is not None:
                put(self, name, _vector(value, name))
        if self.object_id is None:
            given = [n for n in SIGNALS if getattr(self, n) is not None]
            if given:
                raise ConfigError(f"a sample without object_id cannot carry {given}")


_EMPTY = ConsoleSample()


class Trace:
    """The run being recorded: cheap appends, then :meth:`freeze`.

    Args:
        scenario: Scenario name.
        seed: Random seed of the run.
        duration_s: Planned run duration [s], > 0.
        consoles: Console ids.
        objects: Object id -> joint count, or just the object ids (each joint
            count is then taken from the object's first ``q_true``).

    Raises:
        ConfigError: Empty, duplicate or non-string ids, bad joint counts, bad
            duration or seed.
    """

    def __init__(
        self,
        scenario: str,
        seed: int,
        duration_s: float,
        consoles: Sequence[str],
        objects: Mapping[str, int] | Sequence[str],
    ) -> None:
        if not isinstance(scenario, str) or not scenario:
            raise ConfigError(f"scenario must be a non-empty name, got {scenario!r}")
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
            raise ConfigError(f"seed must be an integer, got {seed!r}")
        duration = finite(duration_s, "duration_s")
        if duration <= 0.0:
            raise ConfigError(f"duration_s must be > 0 s, got {duration_s!r}")
        self.scenario: str = scenario
        self.seed: int = int(seed)
        self.duration_s: float = duration
        self.consoles: tuple[str, ...] = _ids(consoles, "console ids")
        self.objects: tuple[str, ...] = _ids(list(objects), "object ids")
        self._nq: dict[str, int | None] = dict.fromkeys(self.objects)
        if isinstance(objects, Mapping):
            for obj, nq in objects.items():
                if isinstance(nq, bool) or not isinstance(nq, numbers.Integral) or nq < 1:
                    raise ConfigError(f"joint count of object {obj!r} must be >= 1, got {nq!r}")
                self._nq[obj] = int(nq)
        self._t: list[float] = []
        self._dt_s: float | None = None
        self._q_true: dict[str, list[FloatArray]] = {o: [] for o in self.objects}
        self._samples: dict[str, list[ConsoleSample]] = {c: [] for c in self.consoles}
        self._delays: dict[str, list[tuple[float, float, float, float]]] = {
            c: [] for c in self.consoles
        }
        self._counts: dict[str, dict[str, int]] = {
            c: dict.fromkeys(COUNTER_NAMES, 0) for c in self.consoles
        }
        self._periods: tuple[Period, ...] = ()
        self._sequence_starts_s: tuple[float, ...] = ()

    def __len__(self) -> int:
        return len(self._t)

    def _check_console(self, console: str) -> None:
        if console not in self._counts:
            raise ConfigError(f"unknown console {console!r}; the trace has {list(self.consoles)!r}")

    def _check_time(self, t: float) -> float | None:
        """Check ``t`` extends the fixed grid; return the spacing to store, if new."""
        if not self._t:
            return None
        dt = t - self._t[-1]
        if dt <= 0.0:
            raise ConfigError(f"sample times must increase: t = {t!r} after {self._t[-1]!r}")
        if self._dt_s is None:
            return dt
        if abs(dt - self._dt_s) > GRID_TOLERANCE_S:
            raise ConfigError(
                f"sample t = {t!r} is off the fixed grid: spacing {dt!r} s, expected "
                f"{self._dt_s!r} s (tolerance {GRID_TOLERANCE_S} s)"
            )
        return None

    def add_sample(
        self,
        t: float,
        q_true: Mapping[str, npt.ArrayLike],
        consoles: Mapping[str, ConsoleSample] | None = None,
    ) -> None:
        """Append one sample time.

        Args:
            t: Sample time [s]; the times must lie on a fixed grid.
            q_true: Object id -> true joint angles ``(nq,)`` [rad], every object.
            consoles: Console id -> its :class:`ConsoleSample`; a console left
                out has no prediction at ``t``.

        Raises:
            ConfigError: Off-grid or non-increasing ``t``; missing or unknown
                objects or consoles; wrong joint counts; non-finite values. The
                trace is unchanged.
        """
        t_s = finite(t, "t")
        new_dt = self._check_time(t_s)
        missing = [o for o in self.objects if o not in q_true]
        unknown = [o for o in q_true if o not in self._nq]
        if missing or unknown:
            raise ConfigError(
                f"q_true must have exactly the objects {list(self.objects)!r}; "
                f"missing {missing!r}, unknown {unknown!r}"
            )
        nq = dict(self._nq)
        truth: dict[str, FloatArray] = {}
        for obj in self.objects:
            vec = _vector(q_true[obj], f"q_true[{obj!r}]")
            if vec is None:
                raise ConfigError(f"q_true[{obj!r}] must be a joint vector, got None")
            if nq[obj] is None:
                nq[obj] = vec.shape[0]
            elif vec.shape[0] != nq[obj]:
                raise ConfigError(
                    f"q_true[{obj!r}] has {vec.shape[0]} joints, the object has {nq[obj]}"
                )
            truth[obj] = vec
        samples = dict(consoles or {})
        for cid, sample in samples.items():
            self._check_console(cid)
            if not isinstance(sample, ConsoleSample):
                raise ConfigError(f"console {cid!r}: expected a ConsoleSample, got {sample!r}")
            if sample.object_id is None:
                continue
            if sample.object_id not in nq:
                raise ConfigError(
                    f"console {cid!r} predicts unknown object {sample.object_id!r}; "
                    f"objects are {list(self.objects)!r}"
                )
            for name in SIGNALS:
                vec = getattr(sample, name)
                if vec is not None and vec.shape[0] != nq[sample.object_id]:
                    raise ConfigError(
                        f"console {cid!r}: {name} has {vec.shape[0]} joints, object "
                        f"{sample.object_id!r} has {nq[sample.object_id]}"
                    )
        # Everything checked: store.
        if new_dt is not None:
            self._dt_s = new_dt
        self._nq = nq
        self._t.append(t_s)
        for obj, vec in truth.items():
            self._q_true[obj].append(vec)
        for cid in self.consoles:
            self._samples[cid].append(samples.get(cid, _EMPTY))

    def add_delay(
        self,
        console: str,
        t: float,
        tau_c_mean_s: float | None,
        tau_u_s: float,
        tau_d_s: float,
    ) -> None:
        """Record the delays console ``console`` measured at time ``t`` [s].

        Args:
            console: Console id.
            t: Observation time [s].
            tau_c_mean_s: Mean measured one-way delay to the other consoles of its
                group [s]; ``None`` if it has none.
            tau_u_s: Measured uplink delay console -> object [s].
            tau_d_s: Measured downlink delay object -> console [s].

        Raises:
            ConfigError: Unknown console, non-finite time, negative delays.
        """
        self._check_console(console)
        row = (
            finite(t, "t"),
            math.nan if tau_c_mean_s is None else _delay(tau_c_mean_s, "tau_c_mean_s"),
            _delay(tau_u_s, "tau_u_s"),
            _delay(tau_d_s, "tau_d_s"),
        )
        self._delays[console].append(row)

    def add_count(self, console: str, name: str, n: int = 1) -> None:
        """Add ``n`` >= 0 to counter ``name`` (one of :data:`COUNTER_NAMES`) of ``console``.

        Raises:
            ConfigError: Unknown console or counter, ``n`` not an integer >= 0.
        """
        self._check_console(console)
        if name not in COUNTER_NAMES:
            raise ConfigError(f"unknown counter {name!r}; valid counters are {COUNTER_NAMES!r}")
        if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 0:
            raise ConfigError(f"a count increment must be an integer >= 0, got {n!r}")
        self._counts[console][name] += int(n)

    def set_periods(
        self,
        periods: Sequence[Period | tuple[float, float, str | None]],
        sequence_starts_s: Sequence[float] = (),
    ) -> None:
        """Set (replace) the sub-task periods and the command-sequence start times.

        Args:
            periods: ``Period`` or ``(t_start_s, t_end_s, primary)``, sorted by
                time and disjoint; ``primary`` a console id or ``None``.
            sequence_starts_s: Start times of command sequences [s], sorted.

        Raises:
            ConfigError: Unsorted or overlapping periods, unknown primary, bad times.
        """
        parsed = tuple(p if isinstance(p, Period) else Period(*p) for p in periods)
        for prev, cur in itertools.pairwise(parsed):
            if cur.t_start_s < prev.t_end_s:
                raise ConfigError(
                    f"periods must be sorted and disjoint: [{cur.t_start_s}, {cur.t_end_s}) "
                    f"starts before [{prev.t_start_s}, {prev.t_end_s}) ends"
                )
        for p in parsed:
            if p.primary is not None:
                self._check_console(p.primary)
        starts = tuple(finite(s, "sequence start") for s in sequence_starts_s)
        if list(starts) != sorted(starts):
            raise ConfigError(f"sequence start times must be sorted, got {list(starts)!r}")
        self._periods = parsed
        self._sequence_starts_s = starts

    def freeze(self) -> FrozenTrace:
        """Convert to read-only arrays and derive the error traces; the trace stays usable."""
        n = len(self._t)
        nq = {o: (v if v is not None else 0) for o, v in self._nq.items()}
        nq_max = max(nq.values())
        obj_index = {o: j for j, o in enumerate(self.objects)}
        q_true = {
            o: np.array(rows, dtype=np.float64).reshape(n, nq[o])
            for o, rows in self._q_true.items()
        }
        raw: dict[str, dict[str, np.ndarray]] = {}
        for cid in self.consoles:
            idx = np.full(n, NO_OBJECT, dtype=np.int64)
            sig = {name: np.full((n, nq_max), np.nan) for name in SIGNALS}
            for k, sample in enumerate(self._samples[cid]):
                if sample.object_id is None:
                    continue
                idx[k] = obj_index[sample.object_id]
                for name in SIGNALS:
                    vec = getattr(sample, name)
                    if vec is not None:
                        sig[name][k, : vec.shape[0]] = vec
            delays = np.array(self._delays[cid], dtype=np.float64).reshape(-1, 4)
            raw[cid] = {"object_idx": idx, "delays": delays, **sig}
        return freeze_trace(
            scenario=self.scenario,
            seed=self.seed,
            duration_s=self.duration_s,
            consoles=self.consoles,
            objects=self.objects,
            joint_counts=nq,
            t_s=np.array(self._t, dtype=np.float64),
            q_true=q_true,
            raw=raw,
            counts=self._counts,
            periods=self._periods,
            sequence_starts_s=self._sequence_starts_s,
        )
