"""Data structures of the fast predictor: setpoint schedule, A^n powers, segments."""

from __future__ import annotations

from collections.abc import Hashable, Iterable
from functools import cache

import numpy as np
import numpy.typing as npt

from mmteleop.checks import FloatArray
from mmteleop.robot_model import controller as ctl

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
            pos = int(self._sort.searchsorted(sv))
        self.ticks = np.insert(self.ticks, pos, tick)
        self.goals = np.insert(self.goals, pos, q, axis=0)
        self._sort = np.insert(self._sort, pos, sv)
        self._keys.insert(pos, key)
        self._where[key] = sv
        return tick

    def extend(
        self, keys: list[Hashable], ticks: npt.NDArray[np.int64], goals: FloatArray
    ) -> int | None:
        """Insert several new setpoints at once; returns the earliest tick added.

        Keys already known (or repeated) are skipped. Appending in tick order is a
        concatenation; otherwise the new rows are merged in with one ``insert`` per array.
        """
        where = self._where
        t = np.asarray(ticks, dtype=np.int64)
        g = np.asarray(goals, dtype=np.float64)
        if any(k in where for k in keys) or len(set(keys)) != len(keys):
            fresh: list[int] = []
            seen: set[Hashable] = set()
            for i, k in enumerate(keys):
                if k not in where and k not in seen:
                    seen.add(k)
                    fresh.append(i)
            if not fresh:
                return None
            t, g = t[fresh], g[fresh]
            new_keys = [keys[i] for i in fresh]
        elif not keys:
            return None
        else:
            new_keys = list(keys)
        n = len(new_keys)
        sv = t * 2**31 + (self._order + np.arange(n))
        self._order += n
        if (self._keys and sv[0] < self._sort[-1]) or (n > 1 and (sv[1:] < sv[:-1]).any()):
            order = np.argsort(sv, kind="stable")
            sv, t, g = sv[order], t[order], g[order]
            new_keys = [new_keys[i] for i in order.tolist()]
            pos = self._sort.searchsorted(sv)
            self.ticks = np.insert(self.ticks, pos, t)
            self.goals = np.insert(self.goals, pos, g, axis=0)
            self._sort = np.insert(self._sort, pos, sv)
            # Back to front, so earlier positions still refer to the old list.
            for p, key in zip(pos.tolist()[::-1], new_keys[::-1], strict=True):
                self._keys.insert(p, key)
        else:
            self.ticks = np.concatenate([self.ticks, t])
            self.goals = np.concatenate([self.goals, g])
            self._sort = np.concatenate([self._sort, sv])
            self._keys.extend(new_keys)
        where.update(zip(new_keys, sv.tolist(), strict=True))
        return int(t.min())

    def replace(self, old: Hashable, new: Hashable, tick: int, q: FloatArray) -> bool:
        """Swap setpoint ``old`` for ``new`` at the same tick in place (False if absent)."""
        sv = self._where.get(old)
        if sv is None or new in self._where or sv >> 31 != tick:
            return False
        pos = int(self._sort.searchsorted(sv))
        del self._where[old]
        self._where[new] = sv
        self._keys[pos] = new
        self.goals = self.goals.copy() if not self.goals.flags.writeable else self.goals
        self.goals[pos] = q
        return True

    def replace_many(
        self,
        olds: list[Hashable],
        news: list[Hashable],
        ticks: list[int],
        goals: FloatArray,
    ) -> list[int]:
        """:meth:`replace` row by row, with one array update; returns the rows replaced."""
        where = self._where
        done: list[int] = []
        svs: list[int] = []
        for i, (old, new, tick) in enumerate(zip(olds, news, ticks, strict=True)):
            sv = where.get(old)
            if sv is None or new in where or sv >> 31 != tick:
                continue
            del where[old]
            where[new] = sv
            done.append(i)
            svs.append(sv)
        if done:
            pos = self._sort.searchsorted(np.array(svs, dtype=np.int64))
            for p, i in zip(pos.tolist(), done, strict=True):
                self._keys[p] = news[i]
            if not self.goals.flags.writeable:
                self.goals = self.goals.copy()
            self.goals[pos] = goals[done]
        return done

    def replace_or_move(
        self,
        olds: list[Hashable],
        news: list[Hashable],
        ticks: list[int],
        goals: FloatArray,
    ) -> int | None:
        """:meth:`replace_many`; rows it cannot replace in place (``old`` unknown, or at
        another tick) become a removal of ``old`` plus an insertion of ``new``, done
        together at the end. Returns the lowest tick that changed (``None``: none)."""
        done = self.replace_many(olds, news, ticks, goals)
        first: int | None = min(ticks[i] for i in done) if done else None
        left = sorted(set(range(len(olds))) - set(done))
        gone = [olds[i] for i in left]
        keys = [news[i] for i in left]
        moved = [ticks[i] for i in left]
        rows = [goals[i] for i in left]
        if keys:
            changed = self.remove_many(gone)
            added = self.extend(keys, np.array(moved, dtype=np.int64), np.array(rows))
            if added is not None:
                changed.append(added)
            if changed:
                low = min(changed)
                first = low if first is None else min(first, low)
        return first

    def remove(self, key: Hashable) -> int | None:
        sv = self._where.pop(key, None)
        if sv is None:
            return None
        pos = int(self._sort.searchsorted(sv))
        tick = int(self.ticks[pos])
        self.ticks = np.delete(self.ticks, pos)
        self.goals = np.delete(self.goals, pos, axis=0)
        self._sort = np.delete(self._sort, pos)
        del self._keys[pos]
        return tick

    def remove_many(self, keys: Iterable[Hashable]) -> list[int]:
        """Forget several setpoints at once; returns the ticks of those that were known."""
        svs = [self._where.pop(k) for k in dict.fromkeys(keys) if k in self._where]
        if not svs:
            return []
        pos = self._sort.searchsorted(np.array(svs, dtype=np.int64))
        gone = self.ticks[pos].tolist()
        self.ticks = np.delete(self.ticks, pos)
        self.goals = np.delete(self.goals, pos, axis=0)
        self._sort = np.delete(self._sort, pos)
        for p in sorted(pos.tolist(), reverse=True):
            del self._keys[p]
        return gone

    def prune_before(self, tick: int) -> int:
        """Forget setpoints that executed before ``tick`` (they can no longer matter);
        returns how many were dropped (indices into the arrays shift by that much)."""
        cut = int(self.ticks.searchsorted(tick, side="left"))
        if cut:
            for key in self._keys[:cut]:
                del self._where[key]
            del self._keys[:cut]
            self.ticks, self.goals, self._sort = (
                self.ticks[cut:],
                self.goals[cut:],
                self._sort[cut:],
            )
        return cut

    def keys_after(self, tick: int) -> list[Hashable]:
        return self._keys[self.first_after(tick) :]

    def first_after(self, tick: int) -> int:
        """Index of the first setpoint with execution tick > ``tick``."""
        return int(self.ticks.searchsorted(tick, side="right"))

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
        return int(self.tick[: self.n].searchsorted(k, side="right")) - 1
