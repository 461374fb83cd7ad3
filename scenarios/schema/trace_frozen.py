"""A finished trace of a scenario run: read-only arrays, derived errors, ``.npz`` and CSV.

:meth:`mmteleop.scenarios.schema.trace.Trace.freeze` (or :func:`load_npz`) builds a
:class:`FrozenTrace`; per console it derives the error traces the metrics read, in
rad, NaN where there is nothing to score::

    err(t)     = mean_j (q_hat_j(t) - q_j(t))      signed
    err_abs(t) = mean_j |q_hat_j(t) - q_j(t)|

with ``q`` the true angles of the object the console predicts at ``t``; the same for
``q_naive`` and ``q_noshare``. A frozen trace saves to and loads from ``.npz`` (raw
data only; the errors are derived again on load) and writes its error traces to CSV.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from mmteleop.checks import FloatArray, IntArray, finite, freeze
from mmteleop.errors import ConfigError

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
SIGNALS = ("q_hat", "q_naive", "q_noshare")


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
        start = finite(self.t_start_s, "t_start_s")
        end = finite(self.t_end_s, "t_end_s")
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
    return freeze(signed), freeze(absolute)


def freeze_trace(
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
    truths = [freeze(np.asarray(q_true[o], dtype=np.float64)) for o in objects]
    per_console: dict[str, ConsoleTrace] = {}
    for cid in consoles:
        r = raw[cid]
        idx = freeze(np.asarray(r["object_idx"], dtype=np.int64))
        sig = {s: freeze(np.asarray(r[s], dtype=np.float64)) for s in SIGNALS}
        delays = np.asarray(r["delays"], dtype=np.float64)
        if idx.shape != (n,) or any(a.shape != (n, nq_max) for a in sig.values()):
            raise ConfigError(f"console {cid!r}: sample arrays do not match {n} samples")
        if delays.ndim != 2 or delays.shape[1] != 4:
            raise ConfigError(f"console {cid!r}: delays must have shape (K, 4), got {delays.shape}")
        if np.any((idx < NO_OBJECT) | (idx >= len(objects))):
            raise ConfigError(f"console {cid!r}: object index out of range")
        errs = {s: _mean_errors(idx, sig[s], truths) for s in SIGNALS}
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
            delay_t_s=freeze(delays[:, 0].copy()),
            tau_c_mean_s=freeze(delays[:, 1].copy()),
            tau_u_s=freeze(delays[:, 2].copy()),
            tau_d_s=freeze(delays[:, 3].copy()),
            counts=MappingProxyType({k: int(counts[cid].get(k, 0)) for k in COUNTER_NAMES}),
        )
    return FrozenTrace(
        scenario=scenario,
        seed=int(seed),
        duration_s=float(duration_s),
        consoles=tuple(consoles),
        objects=tuple(objects),
        joint_counts=MappingProxyType({o: int(joint_counts[o]) for o in objects}),
        t_s=freeze(np.asarray(t_s, dtype=np.float64).copy()),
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
                    **{s: data[f"c{i}_{s}"] for s in SIGNALS},
                }
                for i, cid in enumerate(consoles)
            }
            return freeze_trace(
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
