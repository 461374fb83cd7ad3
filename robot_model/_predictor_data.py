"""Data structures of the fast predictor: setpoint schedule, A^n powers, segments."""

from __future__ import annotations

from collections.abc import Hashable
from functools import cache

import numpy as np
import numpy.typing as npt

from robot_model import controller as ctl
from robot_model.model import FloatArray

POW_TABLE = 4096  # ticks of A^n kept in the direct table


class Schedule:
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


@cache
def powers_for(gains: ctl.Gains, dt: float) -> Powers:
    """The shared power table for one controller (built once per process)."""
    return Powers(np.array(ctl.error_transition(gains, dt)))


class Powers:
    """``A^n`` for any ``n >= 0``: a direct table, then powers of the table's span."""

    def __init__(self, a: FloatArray, size: int = POW_TABLE) -> None:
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


def close(a: FloatArray, b: FloatArray, tol: float) -> bool:
    return bool(np.max(np.abs(a - b)) <= tol)


class Segments:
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
