"""Fusion of primary and auxiliary commands on the command grid (Eq. 24).

Theory of operation
-------------------
Commands live on a fixed grid: tick ``k`` is due at ``t_e = k * period_s``
(50 ms by default). A console's stream maps tick -> joint vector. At the primary,
for every tick where commands overlap, one command goes out, with the tick
unchanged::

    c(k) = (w_ma * c_ma(k) + sum_f w_f * c_f(k)) / (w_ma + sum_f w_f)      (Eq. 24)

the sums running over the auxiliaries ``f`` that have a command at ``k``.

Rules at each tick of the union of all streams:

* primary and >= 1 auxiliary: Eq. 24 (the paper's overlap of execution periods);
* primary only: the primary's own command stands, unchanged;
* one auxiliary only: forwarded unchanged;
* several auxiliaries, no primary (the paper does not say): Eq. 24 without the
  primary term, so the object still gets one command per tick.

A console with weight 0 is muted: its commands count for nothing and it is not
listed as a contributor. A tick where every console that has a command is muted
is refused (there is nothing to send), as are unknown ids, missing or non-finite
or negative weights, non-finite commands and joint vectors of different lengths.

The mean is computed as ``c_ref + sum_i w_i (c_i - c_ref) / sum_i w_i`` with
``c_ref`` the first contributor's command (the primary's when it has one), so a
single contributor and identical commands come out bit-for-bit unchanged.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
import numpy.typing as npt

from mmteleop.checks import FloatArray, IntArray, freeze
from mmteleop.errors import ConfigError, ProtocolError

__all__ = [
    "COMMAND_PERIOD_S",
    "TICK_TOLERANCE_S",
    "FusionResult",
    "fuse",
    "tick_of",
    "time_of_tick",
]

COMMAND_PERIOD_S = 0.05
"""Default command period [s] (the paper sends a command every 50 ms)."""

TICK_TOLERANCE_S = 1e-6
"""How far off the grid a ``t_e`` may be and still map to a tick [s]."""


def _check_period(period_s: float) -> float:
    period = float(period_s)
    if not math.isfinite(period) or period <= 0.0:
        raise ConfigError(f"period_s must be a finite period > 0 s, got {period_s!r}")
    return period


def tick_of(
    t_e_s: float, period_s: float = COMMAND_PERIOD_S, *, tolerance_s: float = TICK_TOLERANCE_S
) -> int:
    """The grid tick ``k`` with ``k * period_s == t_e_s`` (within ``tolerance_s``).

    Args:
        t_e_s: Desired execution time [s].
        period_s: Command period [s], > 0.
        tolerance_s: Largest accepted distance from the grid [s], in ``[0, period_s/2)``.

    Raises:
        ProtocolError: ``t_e_s`` is off the grid by more than ``tolerance_s``.
        ConfigError: Non-finite ``t_e_s``, bad period or tolerance.
    """
    period = _check_period(period_s)
    tol = float(tolerance_s)
    if not (math.isfinite(tol) and 0.0 <= tol < period / 2):
        raise ConfigError(
            f"tolerance_s must be in [0, {period / 2:.6g}) s (half the period), got {tolerance_s!r}"
        )
    t_e = float(t_e_s)
    if not math.isfinite(t_e):
        raise ConfigError(f"t_e_s must be a finite time in s, got {t_e_s!r}")
    k = round(t_e / period)
    off_s = abs(t_e - k * period)
    if off_s > tol:
        raise ProtocolError(
            f"t_e_s = {t_e!r} is {off_s:.3g} s off the {period:.6g} s command grid "
            f"(nearest tick {k} at {k * period!r} s; tolerance {tol:.3g} s)"
        )
    return k


def time_of_tick(tick: int, period_s: float = COMMAND_PERIOD_S) -> float:
    """Execution time of grid tick ``tick``: ``tick * period_s`` [s]."""
    return _check_tick(tick, "tick") * _check_period(period_s)


def _check_tick(tick: object, where: str) -> int:
    if isinstance(tick, bool) or not isinstance(tick, numbers.Integral):
        raise ConfigError(f"{where}: a tick must be an integer, got {tick!r}")
    return int(tick)


@dataclass(frozen=True)
class FusionResult:
    """What the primary sends: one command per tick, and who contributed to it.

    Attributes:
        primary: The primary console's id.
        ticks: Sorted grid ticks, shape ``(n,)`` (read-only).
        commands: Command per tick, shape ``(n, n_joints)`` [rad] (read-only).
        contributors: Per tick, ids of the consoles whose commands made it (the
            primary first, then auxiliaries in stream order); the ``fused_from``
            of the outgoing command.
    """

    primary: str
    ticks: IntArray
    commands: FloatArray
    contributors: tuple[tuple[str, ...], ...]
    _row: Mapping[int, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        rows = {int(k): i for i, k in enumerate(self.ticks)}
        object.__setattr__(self, "_row", MappingProxyType(rows))

    def __len__(self) -> int:
        return len(self.contributors)

    def _index(self, tick: int) -> int:
        try:
            return self._row[_check_tick(tick, "tick")]
        except KeyError:
            raise ConfigError(
                f"tick {tick!r} has no command; result covers {len(self)} ticks"
            ) from None

    def command_at(self, tick: int) -> FloatArray:
        """The outgoing joint vector at ``tick`` (read-only view)."""
        return self.commands[self._index(tick)]

    def fused_from(self, tick: int) -> tuple[str, ...]:
        """Ids of the consoles that contributed to the command at ``tick``."""
        return self.contributors[self._index(tick)]

    @property
    def fused_mask(self) -> npt.NDArray[np.bool_]:
        """Per tick, whether two or more consoles were fused (Eq. 24 applied)."""
        return np.fromiter((len(c) >= 2 for c in self.contributors), bool, len(self))

    @property
    def n_fused(self) -> int:
        """Number of ticks whose command fuses two or more consoles."""
        return sum(len(c) >= 2 for c in self.contributors)

    def fused_counts(self) -> dict[str, int]:
        """Per console, the number of its commands that went into a fused command."""
        counts: dict[str, int] = {}
        for ids in self.contributors:
            if len(ids) >= 2:
                for cid in ids:
                    counts[cid] = counts.get(cid, 0) + 1
        return counts

    def as_dict(self) -> dict[int, FloatArray]:
        """Tick -> outgoing joint vector (read-only views)."""
        return {int(k): self.commands[i] for i, k in enumerate(self.ticks)}


def _check_weights(ids: list[str], weights: Mapping[str, float]) -> FloatArray:
    unknown = [cid for cid in weights if cid not in ids]
    if unknown:
        raise ConfigError(f"weights for unknown console ids {unknown!r}; streams have {ids!r}")
    missing = [cid for cid in ids if cid not in weights]
    if missing:
        raise ConfigError(f"no weight for console ids {missing!r}; weights have {list(weights)!r}")
    out = np.empty(len(ids))
    for i, cid in enumerate(ids):
        w = weights[cid]
        if type(w) is float and 0.0 <= w < math.inf:  # the common case, checked cheaply
            out[i] = w
            continue
        ok = isinstance(w, numbers.Real) and not isinstance(w, bool)
        if not (ok and math.isfinite(float(w)) and float(w) >= 0.0):
            raise ConfigError(f"weight of console {cid!r} must be a finite number >= 0, got {w!r}")
        out[i] = float(w)
    return out


def _stack_stream(cid: str, stream: Mapping[int, npt.ArrayLike]) -> tuple[IntArray, FloatArray]:
    if stream and all(type(k) is int for k in stream):
        # Fast path (plain int ticks, equal-length finite vectors); anything else goes
        # through the checks below, which name the offending entry.
        try:
            values = np.array(list(stream.values()), dtype=np.float64)
        except ValueError:
            values = np.empty((0, 0))
        if values.ndim == 2 and values.shape[1] > 0 and np.isfinite(values).all():
            return np.fromiter(stream, dtype=np.int64, count=len(stream)), values
    ticks = np.array([_check_tick(k, f"stream of {cid!r}") for k in stream], dtype=np.int64)
    rows: list[FloatArray] = []
    for k, c in stream.items():
        vec = np.asarray(c, dtype=np.float64)
        if vec.ndim != 1 or vec.size == 0:
            raise ConfigError(
                f"command of console {cid!r} at tick {k} must be a non-empty 1-D joint "
                f"vector, got shape {vec.shape}"
            )
        if rows and vec.shape != rows[0].shape:
            raise ConfigError(
                f"command of console {cid!r} at tick {k} has {vec.size} joints, "
                f"its earlier commands have {rows[0].size}"
            )
        if not np.all(np.isfinite(vec)):
            raise ConfigError(f"command of console {cid!r} at tick {k} is not finite: {vec!r}")
        rows.append(vec)
    values = np.stack(rows) if rows else np.empty((0, 0))
    return ticks, values


def fuse(
    primary_id: str,
    streams: Mapping[str, Mapping[int, npt.ArrayLike]],
    weights: Mapping[str, float],
) -> FusionResult:
    """Fuse the group's command streams tick by tick (Eq. 24; rules in the module doc).

    Args:
        primary_id: The primary console's id; must have a stream (possibly empty).
        streams: Console id -> (tick -> joint vector [rad]) for the primary and the
            auxiliaries whose commands reached the primary.
        weights: Console id -> weight >= 0, one for every stream.

    Returns:
        The outgoing commands over the union of all ticks, with their contributors.

    Raises:
        ConfigError: Unknown or missing ids, bad weights, all-muted ticks,
            non-integer ticks, non-finite commands or mismatched joint counts.
    """
    if primary_id not in streams:
        raise ConfigError(
            f"primary {primary_id!r} has no stream; streams have {list(streams)!r} "
            "(pass an empty stream when the primary has no commands)"
        )
    ids = [primary_id, *(cid for cid in streams if cid != primary_id)]
    w = _check_weights(ids, weights)
    stacked = [_stack_stream(cid, streams[cid]) for cid in ids]

    n_joints = {v.shape[1] for _, v in stacked if v.size}
    if len(n_joints) > 1:
        counts = {cid: v.shape[1] for cid, (_, v) in zip(ids, stacked, strict=True) if v.size}
        raise ConfigError(f"joint vectors differ in length between consoles: {counts!r}")
    n_j = n_joints.pop() if n_joints else 0

    all_ticks = np.unique(np.concatenate([t for t, _ in stacked]))
    n = all_ticks.size
    values = np.zeros((len(ids), n, n_j))
    present = np.zeros((len(ids), n), dtype=bool)
    for i, (t, v) in enumerate(stacked):
        if t.size == 0:
            continue
        idx = np.searchsorted(all_ticks, t)
        values[i, idx] = v
        present[i, idx] = True

    wp = w[:, None] * present  # (consoles, ticks)
    den = wp.sum(axis=0)
    muted = np.flatnonzero(den == 0.0)
    if muted.size:
        j = muted[0]
        who = [cid for i, cid in enumerate(ids) if present[i, j]]
        raise ConfigError(
            f"at tick {int(all_ticks[j])} every console with a command has weight 0: {who!r}; "
            "at least one contributor needs a weight > 0"
        )
    contrib = wp > 0.0
    ref_row = np.argmax(contrib, axis=0)  # first contributor: primary when it contributes
    ref = values[ref_row, np.arange(n)]
    num = np.einsum("cn,cnj->nj", wp, values - ref[None])
    commands = ref + num / den[:, None]

    patterns: dict[tuple[bool, ...], tuple[str, ...]] = {}
    rows: list[tuple[str, ...]] = []
    for col in map(tuple, contrib.T.tolist()):
        ids_on = patterns.get(col)
        if ids_on is None:
            ids_on = patterns[col] = tuple(cid for cid, on in zip(ids, col, strict=True) if on)
        rows.append(ids_on)
    contributors = tuple(rows)
    return FusionResult(
        primary=primary_id,
        ticks=freeze(all_ticks.astype(np.int64)),
        commands=freeze(commands),
        contributors=contributors,
    )
