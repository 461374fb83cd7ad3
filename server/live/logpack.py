"""Packed rows of the session log: many derived rows in one, read back as they were.

The log's bulk is rows the server derives itself: an arm's state sample 20 times
a second, each sample's copy handed (or dropped) for every console, the probes
and echoes relayed, what the hosted parties emit. :class:`~mmteleop.server.live.sessionlog.
SessionLog` keeps them in a :class:`Pack` for 5 s (``PACK_S``) and stores the pack
as one ``events`` row (``dir = 'packed'``, ``body`` this module's blob); input
(``in``), events and refusals stay one row each, committed as before.

A pack is ``MAGIC`` and a zlib stream of a JSON header, a NUL, and float64/int64
arrays. State-sample bodies of one arm are stored column by column (a float64
array per numeric field, the constant ones compress to almost nothing); every
other body is kept as its text. Every value comes back exactly (float64), so what
reads a pack (:func:`expand`) gets the rows it would have got, in the same order:
each item records the id of the ``events`` row appended just before it and its
place after that row (``sub``), and comes back with the id ``after + sub / 2**20``.
"""

from __future__ import annotations

import json
import zlib
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

MAGIC = b"MMP1"
SUB_SCALE = 1 << 20
"""Items after one ``events`` row in a pack are at ``after + sub / SUB_SCALE`` (sub < it)."""

PACKED_DIRS = frozenset({"sample", "emit", "out", "drop", "deliver"})
"""Rows the server derives (never input it acknowledges): these are packed."""
PACKED_IN_KINDS = frozenset({"delay_probe", "delay_echo"})
"""Input that is packed too: the consoles' delay measurement traffic (many small rows;
``score`` reads the delay rows the consoles report, which are never packed)."""
ZMAGIC = b"MMZ1"
"""A stored row's body compressed on its own (bodies of at least ``ZIP_MIN`` bytes)."""
ZIP_MIN = 512
REF_MIN = 96
"""A packed body this long that repeats a recent stored row's body is kept as a reference;
so is an input row's (a fused chunk that goes to the arm and to the node is logged once)."""
RMAGIC = b"MMR1"
"""A stored input row's body that is the body of an earlier stored row: ``RMAGIC`` and
that row's id (decimal). Readers resolve it (the SQL function ``mm_ref``)."""


def is_packed(row: Row) -> bool:
    """Whether ``row`` goes into a pack."""
    return row[3] in PACKED_DIRS or (row[3] == "in" and row[6] in PACKED_IN_KINDS)


CMAGIC = b"MMC1"
"""A stored row's JSON body whose lists of like objects (a sequence's setpoints) are
kept column by column, compressed."""


def zip_body(body: Any) -> Any:
    """A stored row's body as it goes to disk (long texts compressed)."""
    if not isinstance(body, str) or len(body) < ZIP_MIN:
        return body
    try:
        obj = json.loads(body)
    except ValueError:
        obj = None
    if isinstance(obj, dict):
        spec: dict[str, Any] = {}
        arrays: list[bytes] = []
        for key, val in obj.items():
            if (isinstance(val, list) and len(val) >= 4
                    and all(isinstance(v, dict) for v in val)):  # fmt: skip
                cols = _columns(val)
                if cols is not None:
                    spec[key] = cols[0]
                    arrays += [_shuffle(a, max(c[2], 1))
                               for a, c in zip(cols[1], [c for c in cols[0] if c[1] == "f"],
                                               strict=True)]  # fmt: skip
                    obj[key] = len(val)
        if spec:
            head = json.dumps({"obj": obj, "cols": spec}, separators=(",", ":")).encode()
            return CMAGIC + zlib.compress(head + b"\0" + b"".join(arrays), 6)
    return ZMAGIC + zlib.compress(body.encode(), 6)


def unzip_body(body: Any) -> Any:
    """A stored row's body as it was appended (the SQL function ``mm_body``); a
    column-wise one comes back with every value exact, written by Python's json."""
    if isinstance(body, bytes) and body[:4] == ZMAGIC:
        return zlib.decompress(body[4:]).decode()
    if isinstance(body, bytes) and body[:4] == CMAGIC:
        payload = zlib.decompress(body[4:])
        cut = payload.index(b"\0")
        head = json.loads(payload[:cut])
        obj, pos = head["obj"], cut + 1
        for key, spec in head["cols"].items():
            m = int(obj[key])
            cols: list[tuple[str, list[Any]]] = []
            for name, how, width in spec:
                if how == "f":
                    w = max(width, 1)
                    arr = _unshuffle(payload[pos : pos + m * w * 8], "<f8", m * w, w)
                    pos += m * w * 8
                    cols.append((name, arr.tolist() if width == 0 else
                                 arr.reshape(m, width).tolist()))  # fmt: skip
                else:
                    cols.append((name, width))
            obj[key] = [{name: v[j] for name, v in cols} for j in range(m)]
        return json.dumps(obj, separators=(",", ":"))
    return body

def ref_of(body: Any) -> int | None:
    """The id a stored body refers to (the SQL function ``mm_ref``), or None."""
    if isinstance(body, bytes) and body[:4] == RMAGIC:
        return int(body[4:])
    return None


Row = tuple[float, float, int, str, str | None, str | None, str | None, float | None, Any]
"""``(t, wall, run, dir, src, dst, kind, t_due, body)`` as appended."""


@dataclass
class Pack:
    """The derived rows of ``PACK_S`` seconds, waiting to be stored as one row."""

    run: int
    rows: list[Row] = field(default_factory=list)
    after: list[int] = field(default_factory=list)
    sub: list[int] = field(default_factory=list)
    refs: dict[int, int] = field(default_factory=dict)  # item -> id of a row with its body

    def add(self, row: Row, after: int, sub: int, ref: int | None = None) -> None:
        if ref is not None:
            self.refs[len(self.rows)] = ref
        self.rows.append(row)
        self.after.append(after)
        self.sub.append(sub)

    def as_row(self) -> Row:
        """The ``events`` row of this pack (its blob is encoded later, off the loop)."""
        first = self.rows[0]
        t_max = max(r[0] for r in self.rows)  # t_due: the latest time in the pack
        return (first[0], first[1], self.run, "packed", None, None, "rows", t_max, self)

    def encode(self) -> bytes:
        """The blob (see the module's docstring)."""
        rows = self.rows
        n = len(rows)
        wall0 = rows[0][1]
        due_code = [0 if r[7] is None else 1 if r[7] == r[0] else 2 for r in rows]
        after = np.array(self.after, dtype="<i8")
        arrays: list[np.ndarray] = [
            np.array([r[0] for r in rows], dtype="<f8"),
            np.array([r[1] for r in rows], dtype="<f8"),
            np.array(due_code, dtype="u1"),
            np.array([r[7] for r, c in zip(rows, due_code, strict=True) if c == 2], dtype="<f8"),
            np.diff(after, prepend=after[:1]),
            np.array(self.sub, dtype="<i8"),
        ]
        keys: dict[tuple[Any, ...], int] = {}
        key_of = [keys.setdefault((r[3], r[4], r[5], r[6]), len(keys)) for r in rows]
        arrays.append(np.array(key_of, dtype="<u2"))
        widths = [1] * len(arrays)
        texts: dict[str, str] = {}
        samples: dict[str, dict[str, Any]] = {}
        groups: dict[str, list[int]] = {}
        parsed: dict[int, Any] = {}
        for i, r in enumerate(rows):
            if r[8] is None or i in self.refs:
                continue
            try:
                obj = json.loads(r[8])
            except ValueError:
                obj = None
            if isinstance(obj, dict) and obj:
                # Bodies of one kind and source, their keys in one order: columns (the
                # values come back exactly; the text as Python's json writes them).
                parsed[i] = obj
                groups.setdefault(f"{r[6]}|{r[4]}|{'|'.join(obj)}", []).append(i)
            else:  # kept as its text (whatever the encoding would not give back as is)
                texts[str(i)] = str(r[8])
        for key, idx in groups.items():
            cols = _columns([parsed[i] for i in idx])
            if cols is None:
                texts.update({str(i): str(rows[i][8]) for i in idx})
                continue
            spec, data = cols
            samples[key] = {"idx": idx, "cols": spec}
            arrays.extend(data)
            widths.extend(max(c[2], 1) for c in spec if c[1] == "f")
        header = {
            "n": n,
            "wall0": wall0,
            "after0": int(after[0]),
            "sizes": [len(a) for a in arrays[:7]],
            "keys": list(keys),
            "text": texts,
            "samples": samples,
            "ref": {str(i): rid for i, rid in self.refs.items()},
        }
        payload = json.dumps(header, separators=(",", ":")).encode() + b"\0"
        payload += b"".join(_shuffle(a, w) for a, w in zip(arrays, widths, strict=True))
        return MAGIC + zlib.compress(payload, 6)


def _shuffle(a: np.ndarray, width: int) -> bytes:
    """The array (``width`` values a row) as bytes that compress: each value XOR-ed
    (floats) or less (integers) the one a row before, then by byte plane (all first
    bytes, then all second ...), so the bytes that stay alike sit together."""
    a = np.ascontiguousarray(a)
    if a.dtype.kind == "f":
        u = a.view("<u8").reshape(-1, width)
        d = u.copy()
        d[1:] ^= u[:-1]
    elif a.dtype.itemsize == 8:
        v = a.reshape(-1, width)
        d = v.copy()
        d[1:] -= v[:-1]
    else:
        d = a
    return np.ascontiguousarray(d).view("u1").reshape(-1, a.itemsize).T.tobytes()


def _unshuffle(data: bytes, dtype: str, count: int, width: int = 1) -> np.ndarray:
    item = np.dtype(dtype).itemsize
    planes = np.frombuffer(data, dtype="u1", count=count * item).reshape(item, count)
    raw = planes.T.copy()
    if np.dtype(dtype).kind == "f":
        d = raw.view("<u8").reshape(-1, width)
        return np.bitwise_xor.accumulate(d, axis=0).view(dtype).reshape(-1)
    if item == 8:
        d = raw.view(dtype).reshape(-1, width)
        return np.cumsum(d, axis=0).astype(dtype).reshape(-1)
    return raw.view(dtype).reshape(-1)


class Packer:
    """Routes appended rows: derived ones into packs of ``window_s``, the others out as they are.

    Args:
        next_id: the id the next stored row will get (SQLite's max + 1).
        store: called with each row to store, in order (a closed pack is one).
        window_s: a pack spans at most this much session time [s].
    """

    def __init__(self, next_id: int, store: Callable[[Row], None], window_s: float) -> None:
        self.next_id = next_id
        self._store = store
        self.window_s = window_s
        self.pack: Pack | None = None
        self._sub = 0  # rows packed since the last stored row
        self._recent: OrderedDict[str, int] = OrderedDict()  # long stored bodies -> row id

    def add(self, row: Row) -> None:
        """Append one row (packed if derived)."""
        pack = self.pack
        if is_packed(row) and self._sub < SUB_SCALE - 1:
            if pack is not None and (row[0] - pack.rows[0][0] >= self.window_s
                                     or row[2] != pack.run):  # fmt: skip
                self.close()
                pack = None
            if pack is None:
                pack = self.pack = Pack(row[2])
            self._sub += 1
            body = row[8]
            ref = self._recent.get(body) if isinstance(body, str) and len(body) >= REF_MIN else None
            pack.add(row, self.next_id - 1, self._sub, ref)
        else:
            self.store(row)

    def store(self, row: Row) -> None:
        body = row[8]
        if isinstance(body, str) and len(body) >= REF_MIN:
            rid = self._recent.get(body) if row[3] == "in" else None
            if rid is not None:  # input repeating a stored body: logged once, referred to
                self._recent.move_to_end(body)
                row = (*row[:8], RMAGIC + str(rid).encode())
            else:
                self._recent[body] = self.next_id
                if len(self._recent) > 256:
                    self._recent.popitem(last=False)
        self._store(row)
        self.next_id += 1
        self._sub = 0

    def close(self) -> None:
        """Store the open pack, if any."""
        if self.pack is not None:
            pack, self.pack = self.pack, None
            self.store(pack.as_row())

    def opened_at(self) -> float | None:
        """Unix time of the open pack's first row, or None."""
        return None if self.pack is None else self.pack.rows[0][1]


def _columns(dicts: list[dict[str, Any]]) -> tuple[list[list[Any]], list[np.ndarray]] | None:
    """Uniform sample dicts as columns: ``[[key, "f", width] | [key, "j", values]]``."""
    keys = list(dicts[0])
    if any(list(d) != keys for d in dicts):
        return None
    spec: list[list[Any]] = []
    data: list[np.ndarray] = []
    for k in keys:
        vals = [d[k] for d in dicts]
        if all(type(v) is float for v in vals):
            spec.append([k, "f", 0])
            data.append(np.array(vals, dtype="<f8"))
        elif (all(type(v) is list for v in vals) and len({len(v) for v in vals}) == 1
              and vals[0] and all(type(x) is float for v in vals for x in v)):  # fmt: skip
            spec.append([k, "f", len(vals[0])])
            data.append(np.array(vals, dtype="<f8").reshape(-1))
        else:
            spec.append([k, "j", vals])
    return spec, data


def expand(pack_run: int, blob: bytes,
           lookup: Callable[[int], str | None] | None = None) -> list[tuple[Any, ...]]:  # fmt: skip
    """The rows of a pack: ``(id, t, wall, run, dir, src, dst, kind, t_due, body)``.

    ``lookup(id)`` gives the body of a stored row (for bodies kept as references).

    Raises:
        ValueError: not a pack of this format.
    """
    if not isinstance(blob, bytes | bytearray | memoryview) or bytes(blob[:4]) != MAGIC:
        raise ValueError("not a packed-rows blob (no MMP1 header)")
    payload = zlib.decompress(bytes(blob[4:]))
    cut = payload.index(b"\0")
    header = json.loads(payload[:cut])
    n = int(header["n"])
    buf, pos = payload[cut + 1 :], 0

    def take(count: int, dtype: str, width: int = 1) -> np.ndarray:
        nonlocal pos
        size = count * np.dtype(dtype).itemsize
        arr = _unshuffle(buf[pos : pos + size], dtype, count, width)
        pos += size
        return arr

    sizes = header["sizes"]
    t = take(sizes[0], "<f8")
    wall = take(sizes[1], "<f8")
    code = take(sizes[2], "u1")
    other_due = iter(take(sizes[3], "<f8").tolist())
    t_due = [None if c == 0 else float(t[i]) if c == 1 else next(other_due)
             for i, c in enumerate(code.tolist())]  # fmt: skip
    after = int(header["after0"]) + np.cumsum(take(sizes[4], "<i8"))
    sub = take(sizes[5], "<i8")
    keys = [tuple(k) for k in header["keys"]]
    key_of = take(sizes[6], "<u2").tolist()
    bodies: list[str | None] = [None] * n
    for i, text in header["text"].items():
        bodies[int(i)] = text
    for i, rid in header.get("ref", {}).items():
        if lookup is None:
            raise ValueError("a pack refers to stored rows: expand it with a lookup")
        bodies[int(i)] = lookup(int(rid))
    for group in header["samples"].values():
        idx = group["idx"]
        m = len(idx)
        cols: list[tuple[str, list[Any]]] = []
        for key, how, width in group["cols"]:
            if how == "f":
                arr = take(m * max(width, 1), "<f8", max(width, 1))
                vals = arr.tolist() if width == 0 else arr.reshape(m, width).tolist()
                cols.append((key, vals))
            else:
                cols.append((key, width))  # "j": the values themselves
        for j, i in enumerate(idx):
            bodies[i] = json.dumps({k: v[j] for k, v in cols}, separators=(",", ":"))
    out = []
    for i in range(n):
        d, src, dst, kind = keys[key_of[i]]
        out.append((int(after[i]) + int(sub[i]) / SUB_SCALE, float(t[i]), float(wall[i]),
                    pack_run, d, src, dst, kind, t_due[i], bodies[i]))  # fmt: skip
    return out
