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
into a :class:`FrozenTrace` of read-only numpy arrays and derives, per console,
the error traces the metrics read, in rad, NaN where there is nothing to score::

    err(t)     = mean_j (q_hat_j(t) - q_j(t))      signed
    err_abs(t) = mean_j |q_hat_j(t) - q_j(t)|

with ``q`` the true angles of the object the console predicts at ``t``; the same
for ``q_naive`` and ``q_noshare``. A frozen trace saves to and loads from
``.npz`` (raw data only; the errors are derived again on load) and writes its
error traces to CSV for plotting.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import numpy.typing as npt

from mmteleop.errors import ConfigError

__all__ = [
    "COUNTER_NAMES",
    "ERRORS_CSV_COLUMNS",
    "GRID_TOLERANCE_S",
    "NO_OBJECT",
    "RAD_TO_MDEG",
    "ConsoleSample",
    "ConsoleTrace",
    "FrozenTrace",
    "Period",
    "Trace",
    "load_npz",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

COUNTER_NAMES = ("late", "rejected", "fused", "sent")
"""The per-console counters a trace keeps (commands late, rejected, fused, sent)."""

GRID_TOLERANCE_S = 1e-6
"""How far a sample spacing may differ from the first spacing [s]."""

RAD_TO_MDEG = 180e3 / math.pi
"""Factor from rad to mdeg (1e-3 degree), the paper's unit."""

NO_OBJECT = -1
"""Object index of a sample where the console predicts no object."""

ERRORS_CSV_COLUMNS = (
    "t_s", "console", "e_signed_mdeg", "e_abs_mdeg", "naive_abs_mdeg", "noshare_abs_mdeg", "object"
)  # fmt: skip
"""Columns of :meth:`FrozenTrace.errors_csv`."""

_FORMAT = "mmteleop.trace"
_VERSION = 1
_SIGNALS = ("q_hat", "q_naive", "q_noshare")


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _finite(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigError(f"{name} must be a real number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ConfigError(f"{name} must be finite, got {value!r}")
    return out


def _delay(value: object, name: str) -> float:
    out = _finite(value, name)
    if out < 0.0:
        raise ConfigError(f"{name} must be a delay >= 0 s, got {value!r}")
    return out


def _vector(value: object, name: str) -> FloatArray | None:
    if value is None:
        return None
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a joint vector of numbers, got {value!r}") from exc
    if arr.ndim != 1 or arr.size == 0:
        raise ConfigError(f"{name} must be a non-empty 1-D joint vector, got shape {arr.shape}")
    if not math.isfinite(arr.sum()) and not np.isfinite(arr).all():  # sum: the cheap test
        raise ConfigError(f"{name} must be finite, got {arr!r}")
    return _readonly(arr)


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
        for name in _SIGNALS:
            object.__setattr__(self, name, _vector(getattr(self, name), name))
        if self.object_id is None:
            given = [n for n in _SIGNALS if getattr(self, n) is not None]
            if given:
                raise ConfigError(f"a sample without object_id cannot carry {given}")


_EMPTY = ConsoleSample()


@dataclass(frozen=True)
class Period:
    """A sub-task period ``[t_start_s, t_end_s)`` and its primary console.

    Attributes:
        t_start_s: Start of the period [s].
        t_end_s: End of the period [s], > ``t_start_s``.
        primary: The primary console during the period, ``None`` if none.
    """

    t_start_s: float
    t_end_s: float
    primary: str | None = None

    def __post_init__(self) -> None:
        start = _finite(self.t_start_s, "t_start_s")
        end = _finite(self.t_end_s, "t_end_s")
        if end <= start:
            raise ConfigError(f"a period must end after it starts, got [{start}, {end})")
        object.__setattr__(self, "t_start_s", start)
        object.__setattr__(self, "t_end_s", end)


@dataclass(frozen=True, eq=False)
class ConsoleTrace:
    """One console's part of a frozen trace; every array is read-only.

    Attributes:
        console: The console id.
        object_idx: ``(N,)`` index into :attr:`FrozenTrace.objects` of the object
            predicted at each sample, :data:`NO_OBJECT` if none.
        q_hat_rad: ``(N, nq_max)`` predicted angles [rad]; NaN where missing and
            beyond the object's joint count.
        q_naive_rad: ``(N, nq_max)`` naive baseline [rad], as ``q_hat_rad``.
        q_noshare_rad: ``(N, nq_max)`` no-sharing baseline [rad], as ``q_hat_rad``.
        err_rad: ``(N,)`` mean over joints of ``q_hat - q_true`` [rad], NaN if none.
        err_abs_rad: ``(N,)`` mean over joints of ``|q_hat - q_true|`` [rad].
        err_naive_rad: ``(N,)`` as ``err_rad`` for the naive baseline.
        err_naive_abs_rad: ``(N,)`` as ``err_abs_rad`` for the naive baseline.
        err_noshare_rad: ``(N,)`` as ``err_rad`` for the no-sharing baseline.
        err_noshare_abs_rad: ``(N,)`` as ``err_abs_rad`` for the no-sharing baseline.
        delay_t_s: ``(K,)`` times of the delay observations [s].
        tau_c_mean_s: ``(K,)`` mean measured delay to the group's other consoles
            [s], NaN when the console had none.
        tau_u_s: ``(K,)`` measured uplink delay console -> object [s].
        tau_d_s: ``(K,)`` measured downlink delay object -> console [s].
        counts: Counter name (:data:`COUNTER_NAMES`) -> count.
    """

    console: str
    object_idx: IntArray
    q_hat_rad: FloatArray
    q_naive_rad: FloatArray
    q_noshare_rad: FloatArray
    err_rad: FloatArray
    err_abs_rad: FloatArray
    err_naive_rad: FloatArray
    err_naive_abs_rad: FloatArray
    err_noshare_rad: FloatArray
    err_noshare_abs_rad: FloatArray
    delay_t_s: FloatArray
    tau_c_mean_s: FloatArray
    tau_u_s: FloatArray
    tau_d_s: FloatArray
    counts: Mapping[str, int]


@dataclass(frozen=True, eq=False)
class FrozenTrace:
    """A finished, read-only trace (:meth:`Trace.freeze`, :func:`load_npz`).

    Attributes:
        scenario: Scenario name.
        seed: Random seed of the run.
        duration_s: Planned run duration [s].
        consoles: Console ids, in order.
        objects: Object ids, in order (the targets of ``object_idx``).
        joint_counts: Object id -> number of joints.
        t_s: ``(N,)`` sample times on a fixed grid [s].
        q_true_rad: Object id -> ``(N, nq)`` true joint angles [rad].
        per_console: Console id -> its :class:`ConsoleTrace`.
        periods: Sub-task periods, sorted and disjoint.
        sequence_starts_s: Start times of command sequences [s], sorted.
    """

    scenario: str
    seed: int
    duration_s: float
    consoles: tuple[str, ...]
    objects: tuple[str, ...]
    joint_counts: Mapping[str, int]
    t_s: FloatArray
    q_true_rad: Mapping[str, FloatArray]
    per_console: Mapping[str, ConsoleTrace]
    periods: tuple[Period, ...]
    sequence_starts_s: tuple[float, ...]

    @property
    def n_samples(self) -> int:
        """Number of sample times ``N``."""
        return int(self.t_s.shape[0])

    def console(self, console_id: str) -> ConsoleTrace:
        """The trace of console ``console_id``.

        Raises:
            ConfigError: Unknown console id.
        """
        try:
            return self.per_console[console_id]
        except KeyError:
            raise ConfigError(
                f"unknown console {console_id!r}; the trace has {list(self.consoles)!r}"
            ) from None

    def save_npz(self, path: str | Path) -> Path:
        """Save the raw data (not the derived errors) to a compressed ``.npz``.

        Args:
            path: Target file; numpy appends ``.npz`` if the name lacks it.

        Returns:
            The path written.
        """
        meta = {
            "format": _FORMAT,
            "version": _VERSION,
            "scenario": self.scenario,
            "seed": self.seed,
            "duration_s": self.duration_s,
            "consoles": list(self.consoles),
            "objects": list(self.objects),
            "joint_counts": dict(self.joint_counts),
            "periods": [[p.t_start_s, p.t_end_s, p.primary] for p in self.periods],
            "sequence_starts_s": list(self.sequence_starts_s),
            "counts": {c: dict(ct.counts) for c, ct in self.per_console.items()},
        }
        arrays: dict[str, np.ndarray] = {"meta": np.array(json.dumps(meta)), "t_s": self.t_s}
        for j, obj in enumerate(self.objects):
            arrays[f"q_true_{j}"] = self.q_true_rad[obj]
        for i, cid in enumerate(self.consoles):
            ct = self.per_console[cid]
            arrays[f"c{i}_object_idx"] = ct.object_idx
            arrays[f"c{i}_q_hat"] = ct.q_hat_rad
            arrays[f"c{i}_q_naive"] = ct.q_naive_rad
            arrays[f"c{i}_q_noshare"] = ct.q_noshare_rad
            arrays[f"c{i}_delays"] = np.column_stack(
                [ct.delay_t_s, ct.tau_c_mean_s, ct.tau_u_s, ct.tau_d_s]
            ).reshape(-1, 4)
        out = Path(path)
        np.savez_compressed(out, **arrays)  # type: ignore[arg-type]
        return out if out.suffix == ".npz" else out.with_name(out.name + ".npz")

    def errors_csv(self, path: str | Path) -> Path:
        """Write the per-console error traces for plotting, one row per console and sample.

        Columns :data:`ERRORS_CSV_COLUMNS` (errors in mdeg); empty cells where there
        is nothing to score.
        Rows are grouped by console, in time order.

        Returns:
            The path written.
        """
        out = Path(path)
        with out.open("w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(ERRORS_CSV_COLUMNS)
            for cid in self.consoles:
                ct = self.per_console[cid]
                cols = [
                    ct.err_rad * RAD_TO_MDEG,
                    ct.err_abs_rad * RAD_TO_MDEG,
                    ct.err_naive_abs_rad * RAD_TO_MDEG,
                    ct.err_noshare_abs_rad * RAD_TO_MDEG,
                ]
                for k in range(self.n_samples):
                    j = int(ct.object_idx[k])
                    writer.writerow(
                        [repr(float(self.t_s[k])), cid]
                        + [_cell(float(col[k])) for col in cols]
                        + [self.objects[j] if j != NO_OBJECT else ""]
                    )
        return out


def _cell(value: float) -> str:
    return repr(value) if math.isfinite(value) else ""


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
        duration = _finite(duration_s, "duration_s")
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
        t_s = _finite(t, "t")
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
            for name in _SIGNALS:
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
            _finite(t, "t"),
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
        starts = tuple(_finite(s, "sequence start") for s in sequence_starts_s)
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
            sig = {name: np.full((n, nq_max), np.nan) for name in _SIGNALS}
            for k, sample in enumerate(self._samples[cid]):
                if sample.object_id is None:
                    continue
                idx[k] = obj_index[sample.object_id]
                for name in _SIGNALS:
                    vec = getattr(sample, name)
                    if vec is not None:
                        sig[name][k, : vec.shape[0]] = vec
            delays = np.array(self._delays[cid], dtype=np.float64).reshape(-1, 4)
            raw[cid] = {"object_idx": idx, "delays": delays, **sig}
        return _build(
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


def _mean_errors(
    object_idx: IntArray,
    q: FloatArray,
    q_true: Sequence[FloatArray],
) -> tuple[FloatArray, FloatArray]:
    """Signed and absolute mean-over-joints error per sample [rad], NaN where unscored."""
    n = object_idx.shape[0]
    signed = np.full(n, np.nan)
    absolute = np.full(n, np.nan)
    for j, truth in enumerate(q_true):
        rows = object_idx == j
        if not rows.any():
            continue
        diff = q[rows, : truth.shape[1]] - truth[rows]
        signed[rows] = diff.mean(axis=1)
        absolute[rows] = np.abs(diff).mean(axis=1)
    return _readonly(signed), _readonly(absolute)


def _build(
    *,
    scenario: str,
    seed: int,
    duration_s: float,
    consoles: tuple[str, ...],
    objects: tuple[str, ...],
    joint_counts: Mapping[str, int],
    t_s: FloatArray,
    q_true: Mapping[str, np.ndarray],
    raw: Mapping[str, Mapping[str, np.ndarray]],
    counts: Mapping[str, Mapping[str, int]],
    periods: tuple[Period, ...],
    sequence_starts_s: tuple[float, ...],
) -> FrozenTrace:
    """Assemble a frozen trace from raw arrays (shared by freeze and load), checking shapes."""
    n = t_s.shape[0]
    nq_max = max(joint_counts.values())
    for obj in objects:
        if q_true[obj].shape != (n, joint_counts[obj]):
            raise ConfigError(
                f"q_true of {obj!r} has shape {q_true[obj].shape}, "
                f"expected {(n, joint_counts[obj])}"
            )
    truths = [_readonly(np.asarray(q_true[o], dtype=np.float64)) for o in objects]
    per_console: dict[str, ConsoleTrace] = {}
    for cid in consoles:
        r = raw[cid]
        idx = _readonly(np.asarray(r["object_idx"], dtype=np.int64))
        sig = {s: _readonly(np.asarray(r[s], dtype=np.float64)) for s in _SIGNALS}
        delays = np.asarray(r["delays"], dtype=np.float64)
        if idx.shape != (n,) or any(a.shape != (n, nq_max) for a in sig.values()):
            raise ConfigError(f"console {cid!r}: sample arrays do not match {n} samples")
        if delays.ndim != 2 or delays.shape[1] != 4:
            raise ConfigError(f"console {cid!r}: delays must have shape (K, 4), got {delays.shape}")
        if np.any((idx < NO_OBJECT) | (idx >= len(objects))):
            raise ConfigError(f"console {cid!r}: object index out of range")
        errs = {s: _mean_errors(idx, sig[s], truths) for s in _SIGNALS}
        per_console[cid] = ConsoleTrace(
            console=cid,
            object_idx=idx,
            q_hat_rad=sig["q_hat"],
            q_naive_rad=sig["q_naive"],
            q_noshare_rad=sig["q_noshare"],
            err_rad=errs["q_hat"][0],
            err_abs_rad=errs["q_hat"][1],
            err_naive_rad=errs["q_naive"][0],
            err_naive_abs_rad=errs["q_naive"][1],
            err_noshare_rad=errs["q_noshare"][0],
            err_noshare_abs_rad=errs["q_noshare"][1],
            delay_t_s=_readonly(delays[:, 0].copy()),
            tau_c_mean_s=_readonly(delays[:, 1].copy()),
            tau_u_s=_readonly(delays[:, 2].copy()),
            tau_d_s=_readonly(delays[:, 3].copy()),
            counts=MappingProxyType({k: int(counts[cid].get(k, 0)) for k in COUNTER_NAMES}),
        )
    return FrozenTrace(
        scenario=scenario,
        seed=int(seed),
        duration_s=float(duration_s),
        consoles=tuple(consoles),
        objects=tuple(objects),
        joint_counts=MappingProxyType({o: int(joint_counts[o]) for o in objects}),
        t_s=_readonly(np.asarray(t_s, dtype=np.float64).copy()),
        q_true_rad=MappingProxyType(dict(zip(objects, truths, strict=True))),
        per_console=MappingProxyType(per_console),
        periods=tuple(periods),
        sequence_starts_s=tuple(float(s) for s in sequence_starts_s),
    )


def load_npz(path: str | Path) -> FrozenTrace:
    """Load a trace written by :meth:`FrozenTrace.save_npz`; the errors are derived again.

    Raises:
        ConfigError: Not a trace file of a version this code reads, or inconsistent arrays.
    """
    with np.load(Path(path), allow_pickle=False) as data:
        try:
            meta: dict[str, Any] = json.loads(str(data["meta"]))
            if meta.get("format") != _FORMAT or meta.get("version") != _VERSION:
                raise ConfigError(
                    f"{path}: not a {_FORMAT} v{_VERSION} file (format {meta.get('format')!r}, "
                    f"version {meta.get('version')!r})"
                )
            consoles = tuple(meta["consoles"])
            objects = tuple(meta["objects"])
            raw = {
                cid: {
                    "object_idx": data[f"c{i}_object_idx"],
                    "delays": data[f"c{i}_delays"],
                    **{s: data[f"c{i}_{s}"] for s in _SIGNALS},
                }
                for i, cid in enumerate(consoles)
            }
            return _build(
                scenario=meta["scenario"],
                seed=meta["seed"],
                duration_s=meta["duration_s"],
                consoles=consoles,
                objects=objects,
                joint_counts=meta["joint_counts"],
                t_s=data["t_s"],
                q_true={o: data[f"q_true_{j}"] for j, o in enumerate(objects)},
                raw=raw,
                counts=meta["counts"],
                periods=tuple(Period(*p) for p in meta["periods"]),
                sequence_starts_s=tuple(meta["sequence_starts_s"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, ConfigError):
                raise
            raise ConfigError(f"{path}: not a readable trace file ({exc!r})") from exc
