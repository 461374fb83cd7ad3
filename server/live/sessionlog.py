"""The session log: every message in and out, every grant, every state sample, in SQLite.

Theory of operation
-------------------
One SQLite database in WAL mode. Rows are appended to an in-memory batch as they
happen and :meth:`SessionLog.flush` commits the batch. Serving for real, the
commits run in a writer thread (:meth:`SessionLog.start_writer`), off the event
loop that stamps and delivers messages: ``flush`` hands the batch over, and what
acknowledges input (a REST answer, an ``ack``) waits for its rows' commit
(:meth:`SessionLog.committed`), so whatever a client has seen acknowledged is on
disk. Delivered frames do not wait: their ``out`` rows follow within a commit.
With ``synchronous=NORMAL`` a committed row survives a crash of the server process
(``kill -9``); ``FULL`` also survives power loss, at an fsync per commit.

Table ``events`` (one row per thing that happened):

=========  ================================================================
column     meaning
=========  ================================================================
``t``      session time [s] (common time base)
``wall``   Unix time [s]
``run``    server run number (1, 2, ... after restarts on the same log)
``dir``    ``in`` (from a console), ``out`` (written to a console socket),
           ``emit`` (sent by a hosted party: node, arm), ``deliver`` (handed
           to a hosted party), ``sample`` (state sample taken), ``event``
           (grant, release, e-stop, connect, lag ...), ``reject`` (refused
           input, with the reason)
``src``    sending party / actor
``dst``    receiving party
``kind``   message kind or event name
``t_due``  scheduled delivery time [s] (emulated link), if any
``body``   JSON of the message or event details
=========  ================================================================

Table ``session``: key/value facts (scenario, token hashes, runs).

Packed rows
-----------
The rows the server derives (``sample``, ``emit``, ``out``, ``drop``,
``deliver``: about 95 % of them, the state samples and their copies) are packed
every ``PACK_S`` (5 s) into one row, ``dir = 'packed'``, whose body is a compressed
blob (:mod:`mmteleop.server.live.logpack`): state samples column by column, float64
exact. Every reader sees them unpacked, in their order, as before: connections
from :func:`open_readonly` and :meth:`SessionLog.rows` read a temporary view
``events`` over the stored rows (packs left out) and the unpacked ones (with
ids between their neighbours' ids). Logs written before packing have no packs
and read as they always did. Input (``in``), events and refusals are never
packed: what acknowledges input still waits for its own row's commit; derived
rows reach the disk within ``PACK_S`` and a commit (a ``kill -9`` loses at most
the last 5 s of them).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import queue
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mmteleop.errors import MMTeleopError
from mmteleop.server.live.logpack import Pack, Packer, expand, ref_of, unzip_body, zip_body

COLUMNS = ("id", "t", "wall", "run", "dir", "src", "dst", "kind", "t_due", "body")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS session (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY,
    t REAL NOT NULL,
    wall REAL NOT NULL,
    run INTEGER NOT NULL,
    dir TEXT NOT NULL,
    src TEXT,
    dst TEXT,
    kind TEXT,
    t_due REAL,
    body TEXT
);
CREATE INDEX IF NOT EXISTS events_dir_kind ON events (dir, kind);
"""

_UNPACKED = """
CREATE TEMP TABLE IF NOT EXISTS unpacked (
    id REAL, t REAL, wall REAL, run INTEGER, dir TEXT, src TEXT, dst TEXT, kind TEXT,
    t_due REAL, body TEXT
);
CREATE TEMP VIEW IF NOT EXISTS events AS
    {stored}
    UNION ALL SELECT * FROM temp.unpacked;
"""
_STORED = (
    "SELECT e.id, e.t, e.wall, e.run, e.dir, e.src, e.dst, e.kind, e.t_due, "
    "COALESCE((SELECT mm_body(r.body) FROM main.events r WHERE r.id = mm_ref(e.body)), "
    "mm_body(e.body)) AS body FROM main.events e WHERE e.dir != 'packed'"
)
"""The rows stored one by one, as appended: bodies unzipped, references resolved."""
_UNPACKED = _UNPACKED.format(stored=_STORED)


def body_functions(db: sqlite3.Connection) -> None:
    """The SQL functions the readers' queries use: ``mm_body`` and ``mm_ref``."""
    db.create_function("mm_body", 1, unzip_body, deterministic=True)
    db.create_function("mm_ref", 1, ref_of, deterministic=True)


def stored_body(db: sqlite3.Connection, rid: int) -> str | None:
    """The body of stored row ``rid`` as appended (a reference resolved), or None."""
    row = db.execute("SELECT body FROM main.events WHERE id = ?", (rid,)).fetchone()
    if row is None:
        return None
    ref = ref_of(row[0])
    return stored_body(db, ref) if ref is not None and ref != rid else unzip_body(row[0])


PACK_S = 5.0
"""Derived rows are packed over this long [s] (session time, and wall time at flush). 5 s
rather than 2 s: the default demo's log is 7 % smaller (docs/live_server.md, "The session
log stays small"), and a ``kill -9`` loses at most the last 5 s of derived rows."""


def unpack_into(db: sqlite3.Connection, after_id: float = 0) -> float:
    """Unpack the packs with ids above ``after_id`` into the connection's temporary view
    ``events`` (created if missing); returns the last pack's id."""
    body_functions(db)
    db.executescript(_UNPACKED)
    last = after_id

    def lookup(rid: int) -> str | None:
        return stored_body(db, rid)

    packs = db.execute(
        "SELECT id, run, body FROM main.events WHERE dir = 'packed' AND id > ? ORDER BY id",
        (after_id,),
    )
    for pid, run, body in packs.fetchall():
        db.executemany("INSERT INTO temp.unpacked VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                       expand(int(run), body, lookup))  # fmt: skip
        last = pid
    return last



class SessionLogError(MMTeleopError):
    """The session log cannot be opened or read."""


@dataclass(frozen=True)
class LogRow:
    """One row of ``events``."""

    id: int
    t: float
    wall: float
    run: int
    dir: str
    src: str | None
    dst: str | None
    kind: str | None
    t_due: float | None
    body: str | None

    def json(self) -> Any:
        """The decoded ``body`` (None if empty)."""
        return None if self.body is None else json.loads(self.body)


class SessionLog:
    """Append-only session log in one SQLite file.

    Args:
        path: the database file (created if missing).
        synchronous: ``"NORMAL"`` (crash-safe) or ``"FULL"`` (power-loss-safe).
    """

    def __init__(self, path: str | Path, synchronous: str = "NORMAL") -> None:
        if synchronous not in ("NORMAL", "FULL"):
            raise SessionLogError(f"synchronous must be 'NORMAL' or 'FULL', got {synchronous!r}")
        self.path = Path(path)
        try:
            # Owner-only, like the token file: the log holds every command and state.
            # SQLite gives its -wal and -shm files the database file's permissions.
            os.close(os.open(self.path, os.O_WRONLY | os.O_CREAT, 0o600))
            os.chmod(self.path, 0o600)
        except OSError as err:
            raise SessionLogError(f"{self.path}: cannot create the session log: {err}") from None
        try:
            self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            # Small pages for a new log: a pack's blob overflows into pages of its own,
            # and its last one is on average half empty (1 KB pages: 0.5 KB a pack).
            self._db.execute("PRAGMA page_size=1024")
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute(f"PRAGMA synchronous={synchronous}")
            self._db.executescript(_SCHEMA)
        except sqlite3.Error as err:
            raise SessionLogError(f"{self.path}: cannot open the session log: {err}") from None
        self.resumed = self.get("runs") is not None
        self.run = int(self.get("runs") or 0) + 1
        self.set("runs", str(self.run))
        # Ids of the rows to come (one writer: SQLite gives max + 1): packed rows record
        # the id of the row stored just before them.
        self._batch: list[tuple[Any, ...]] = []
        next_id = self._db.execute("SELECT MAX(id) FROM main.events").fetchone()[0]
        self._packer = Packer(int(next_id or 0) + 1, self._batch.append, PACK_S)
        self._unpacked_upto: float = 0
        body_functions(self._db)
        self._synchronous = synchronous
        self._writer: _Writer | None = None
        self.flushed_seq = 0  # batches handed to the writer thread
        self.rows_written = 0
        self.taps: list[Callable[[tuple[Any, ...]], None]] = []
        """Called with ``(t, dir, src, dst, kind, body)`` of every appended row (on the
        caller's thread: keep them cheap; the live Foxglove stream queues the row)."""

    # -- key/value ----------------------------------------------------------------
    def get(self, key: str) -> str | None:
        """A session fact, or None."""
        row = self._db.execute("SELECT value FROM session WHERE key = ?", (key,)).fetchone()
        return None if row is None else str(row[0])

    def set(self, key: str, value: str) -> None:
        """Store a session fact (committed at once)."""
        self._db.execute("INSERT OR REPLACE INTO session (key, value) VALUES (?, ?)", (key, value))

    # -- appending ------------------------------------------------------------------
    def append(
        self,
        t: float,
        dir: str,
        *,
        src: str | None = None,
        dst: str | None = None,
        kind: str | None = None,
        body: str | dict[str, Any] | None = None,
        t_due: float | None = None,
    ) -> None:
        """Queue one row; it is on disk after the next :meth:`flush`."""
        if isinstance(body, dict):
            body = json.dumps(body, allow_nan=False, default=str)
        self._packer.add((t, time.time(), self.run, dir, src, dst, kind, t_due, body))
        for tap in self.taps:
            tap((t, dir, src, dst, kind, body))

    @property
    def pending(self) -> int:
        """Rows queued but not yet handed to the database (or to the writer thread)."""
        return len(self._batch)

    def flush(self) -> int:
        """Commit the queued rows (threaded: hand them to the writer); returns how many.

        Raises:
            SessionLogError: the writer thread could not commit an earlier batch.
        """
        if self._writer is not None:
            self._writer.check()
        opened = self._packer.opened_at()
        if opened is not None and time.time() - opened >= PACK_S:
            self._packer.close()
        if not self._batch:
            return 0
        batch = self._batch[:]
        self._batch.clear()  # the packer appends to this very list
        if self._writer is not None:
            self.flushed_seq += 1
            self._writer.put(self.flushed_seq, batch)
        else:
            _insert(self._db, batch)
        self.rows_written += len(batch)
        return len(batch)

    def start_writer(self, loop: asyncio.AbstractEventLoop) -> None:
        """Commit in a thread from now on: :meth:`flush` returns at once, and a caller
        that must not answer before its rows are on disk awaits :meth:`committed`."""
        if self._writer is None:
            self.flush()
            self._writer = _Writer(self.path, self._synchronous, loop)
            self._writer.start()

    async def committed(self, seq: int | None = None) -> None:
        """Wait until the batch ``seq`` (default: the last flushed) is committed."""
        if self._writer is not None:
            await self._writer.wait(self.flushed_seq if seq is None else seq)

    def sync(self) -> None:
        """Block until everything appended so far is committed (reads call it)."""
        self._packer.close()
        self.flush()
        if self._writer is not None:
            self._writer.wait_blocking(self.flushed_seq)

    def close(self) -> None:
        """Flush, stop the writer thread (if any) and close."""
        self._packer.close()
        self.flush()
        if self._writer is not None:
            self._writer.stop()
            self._writer = None
        self._db.close()

    def size_bytes(self) -> int:
        """Bytes the log's rows take on disk (pages in use, WAL included), after a sync."""
        self.sync()
        pages = self._db.execute("PRAGMA page_count").fetchone()[0]
        free = self._db.execute("PRAGMA freelist_count").fetchone()[0]
        size = self._db.execute("PRAGMA page_size").fetchone()[0]
        return int((pages - free) * size)

    # -- reading ----------------------------------------------------------------------
    def last_time(self) -> float | None:
        """The latest session time in the log [s], or None if empty (a pack's ``t_due``
        is the latest time of its rows)."""
        self.sync()
        row = self._db.execute(
            "SELECT MAX(CASE WHEN dir = 'packed' THEN t_due ELSE t END) FROM main.events"
        ).fetchone()
        return None if row is None or row[0] is None else float(row[0])

    def last_wall(self) -> float | None:
        """Unix time [s] of the latest row, or None if empty (to within a pack's span)."""
        self.sync()
        row = self._db.execute("SELECT MAX(wall) FROM main.events").fetchone()
        return None if row is None or row[0] is None else float(row[0])

    def last_samples(self, look_back: int = 60) -> dict[str, dict[str, Any]]:
        """The latest state sample of every object (decoded JSON).

        Reads the unpacked sample rows (logs from before packing) and the last
        ``look_back`` packs, not the whole log (a resumed day-long log starts fast).
        """
        self.sync()
        latest: dict[str, tuple[float, str]] = {}
        rows = self._db.execute(
            "SELECT id, src, body FROM main.events WHERE id IN "
            "(SELECT MAX(id) FROM main.events WHERE dir = 'sample' GROUP BY src)"
        )
        for rid, src, body in rows:
            latest[str(src)] = (float(rid), str(unzip_body(body)))
        packs = self._db.execute(
            "SELECT run, body FROM main.events WHERE dir = 'packed' ORDER BY id DESC LIMIT ?",
            (look_back,),
        )
        for run, blob in packs.fetchall():
            for rid, _, _, _, d, src, _, _, _, body in expand(int(run), blob, self._lookup):
                newer = str(src) not in latest or rid > latest[str(src)][0]
                if d == "sample" and body is not None and newer:
                    latest[str(src)] = (rid, body)
        return {src: json.loads(body) for src, (_, body) in latest.items()}

    def rows(self, where: str = "", params: tuple[Any, ...] = (), *,
             derived: bool = True) -> Iterator[LogRow]:  # fmt: skip
        """Rows in id order; ``where`` is an SQL condition with ``?`` parameters.

        ``derived=False`` reads only the rows stored one by one (input, events,
        refusals, and everything of logs from before packing): no pack is unpacked.
        """
        self.sync()
        sql = "SELECT " + ", ".join(COLUMNS) + " FROM " + self._source(derived)
        if where:
            sql += " WHERE " + where
        for r in self._db.execute(sql + " ORDER BY id", params):
            yield LogRow(*r)

    def count(self, where: str = "", params: tuple[Any, ...] = ()) -> int:
        """Number of rows matching ``where`` (packed rows counted one by one)."""
        self.sync()
        sql = "SELECT COUNT(*) FROM " + self._source(True) + (" WHERE " + where if where else "")
        return int(self._db.execute(sql, params).fetchone()[0])

    def _lookup(self, rid: int) -> str | None:
        return stored_body(self._db, rid)

    def _source(self, derived: bool) -> str:
        if not derived:
            return f"({_STORED})"
        self._unpacked_upto = unpack_into(self._db, self._unpacked_upto)
        return "temp.events"


_INSERT = (
    "INSERT INTO main.events (t, wall, run, dir, src, dst, kind, t_due, body) "
    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)"
)


def _insert(db: sqlite3.Connection, batch: list[tuple[Any, ...]]) -> None:
    # Packs are encoded here: in the writer thread when serving, off the event loop.
    batch = [(*r[:8], r[8].encode() if isinstance(r[8], Pack) else zip_body(r[8]))
             for r in batch]  # fmt: skip
    with db:
        db.execute("BEGIN")
        db.executemany(_INSERT, batch)


class _Writer(threading.Thread):
    """Commits batches on its own connection, off the event loop; tells waiters."""

    def __init__(self, path: Path, synchronous: str, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__(name="mmteleop-log-writer", daemon=True)
        self._db = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
        self._db.execute(f"PRAGMA synchronous={synchronous}")
        self._loop = loop
        self._queue: queue.SimpleQueue[tuple[int, list[tuple[Any, ...]]] | None] = (
            queue.SimpleQueue()
        )
        self._cond = threading.Condition()
        self.done = 0  # the last committed batch
        self.error: BaseException | None = None
        self._waiters: list[tuple[int, asyncio.Future[None]]] = []

    def put(self, seq: int, batch: list[tuple[Any, ...]]) -> None:
        self._queue.put((seq, batch))

    def check(self) -> None:
        if self.error is not None:
            raise SessionLogError(f"the session log writer failed: {self.error}")

    def run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                break
            seq, rows = item
            while True:  # one transaction for everything waiting (a burst)
                try:
                    nxt = self._queue.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    self._queue.put(None)
                    break
                seq, more = nxt
                rows = rows + more
            try:
                _insert(self._db, rows)
            except sqlite3.Error as err:
                self.error = err
            with self._cond:
                self.done = seq
                self._cond.notify_all()
            with contextlib.suppress(RuntimeError):  # the loop is closed: nobody waits
                self._loop.call_soon_threadsafe(self._wake)
        self._db.close()

    def _wake(self) -> None:
        keep = []
        for seq, fut in self._waiters:
            if fut.done():
                continue
            if self.error is not None:
                fut.set_exception(SessionLogError(f"the session log writer failed: {self.error}"))
            elif seq <= self.done:
                fut.set_result(None)
            else:
                keep.append((seq, fut))
        self._waiters = keep

    async def wait(self, seq: int) -> None:
        self.check()
        if seq <= self.done:
            return
        fut = self._loop.create_future()
        self._waiters.append((seq, fut))
        self._wake()  # the commit may have happened meanwhile
        await fut

    def wait_blocking(self, seq: int) -> None:
        with self._cond:
            self._cond.wait_for(lambda: self.done >= seq or self.error is not None, 30.0)
        self.check()

    def stop(self) -> None:
        self._queue.put(None)
        self.join(30.0)
        self.check()


def open_readonly(path: str | Path, *, unpack: bool = True) -> sqlite3.Connection:
    """A read-only connection to a log (for export and tests while a server runs).

    With ``unpack`` (the default), ``events`` on it is the temporary view with every
    pack unpacked (see "Packed rows" above): queries read the rows as logged.
    """
    path = Path(path)
    if not path.is_file():
        raise SessionLogError(f"{path}: no such session log")
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    if unpack:
        try:
            unpack_into(db)
        except (sqlite3.Error, ValueError) as err:
            db.close()
            raise SessionLogError(f"{path}: cannot read the session log: {err}") from None
    return db


def copy_log(src: str | Path, dst: str | Path, *, pack: bool) -> Path:
    """Write ``src``'s rows, in order, to a new log ``dst``: packed (as the server now
    writes them) or unpacked (one row each, as logs were before packing).

    For tools and tests: an old log packed reads back the same (``score``,
    ``export``), and an unpacked copy can be edited with plain SQL.
    """
    dst = Path(dst)
    if dst.exists():
        raise SessionLogError(f"{dst}: exists; copy_log writes a new log")
    db = open_readonly(src)
    out = sqlite3.connect(dst, isolation_level=None)
    try:
        out.executescript(_SCHEMA)
        out.executemany("INSERT INTO session VALUES (?, ?)",
                        db.execute("SELECT key, value FROM main.session").fetchall())  # fmt: skip
        batch: list[tuple[Any, ...]] = []
        store = batch.append
        packer = Packer(1, store, PACK_S) if pack else None
        cols = ", ".join(COLUMNS[1:])
        for row in db.execute(f"SELECT {cols} FROM events ORDER BY id"):
            if packer is not None:
                packer.add(row)
            else:
                store(row)
            if len(batch) >= 10_000:
                _insert(out, batch)
                batch.clear()
        if packer is not None:
            packer.close()
        _insert(out, batch)
    finally:
        db.close()
        out.close()
    return dst
