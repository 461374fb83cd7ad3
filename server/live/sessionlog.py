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
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute(f"PRAGMA synchronous={synchronous}")
            self._db.executescript(_SCHEMA)
        except sqlite3.Error as err:
            raise SessionLogError(f"{self.path}: cannot open the session log: {err}") from None
        self.resumed = self.get("runs") is not None
        self.run = int(self.get("runs") or 0) + 1
        self.set("runs", str(self.run))
        self._batch: list[tuple[Any, ...]] = []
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
        self._batch.append((t, time.time(), self.run, dir, src, dst, kind, t_due, body))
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
        if not self._batch:
            return 0
        batch, self._batch = self._batch, []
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
        """Block until everything flushed so far is committed (reads call it)."""
        self.flush()
        if self._writer is not None:
            self._writer.wait_blocking(self.flushed_seq)

    def close(self) -> None:
        """Flush, stop the writer thread (if any) and close."""
        self.flush()
        if self._writer is not None:
            self._writer.stop()
            self._writer = None
        self._db.close()

    # -- reading ----------------------------------------------------------------------
    def last_time(self) -> float | None:
        """The latest session time in the log [s], or None if empty."""
        self.sync()
        row = self._db.execute("SELECT MAX(t) FROM events").fetchone()
        return None if row is None or row[0] is None else float(row[0])

    def last_wall(self) -> float | None:
        """Unix time [s] of the latest row, or None if empty."""
        self.sync()
        row = self._db.execute("SELECT MAX(wall) FROM events").fetchone()
        return None if row is None or row[0] is None else float(row[0])

    def last_samples(self) -> dict[str, dict[str, Any]]:
        """The latest state sample of every object (decoded JSON)."""
        self.sync()
        out: dict[str, dict[str, Any]] = {}
        rows = self._db.execute(
            "SELECT src, body FROM events WHERE id IN "
            "(SELECT MAX(id) FROM events WHERE dir = 'sample' GROUP BY src)"
        )
        for src, body in rows:
            out[str(src)] = json.loads(body)
        return out

    def rows(self, where: str = "", params: tuple[Any, ...] = ()) -> Iterator[LogRow]:
        """Rows in id order; ``where`` is an SQL condition with ``?`` parameters."""
        self.sync()
        sql = "SELECT " + ", ".join(COLUMNS) + " FROM events"
        if where:
            sql += " WHERE " + where
        for r in self._db.execute(sql + " ORDER BY id", params):
            yield LogRow(*r)

    def count(self, where: str = "", params: tuple[Any, ...] = ()) -> int:
        """Number of rows matching ``where``."""
        self.sync()
        sql = "SELECT COUNT(*) FROM events" + (" WHERE " + where if where else "")
        return int(self._db.execute(sql, params).fetchone()[0])


_INSERT = (
    "INSERT INTO events (t, wall, run, dir, src, dst, kind, t_due, body) "
    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)"
)


def _insert(db: sqlite3.Connection, batch: list[tuple[Any, ...]]) -> None:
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


def open_readonly(path: str | Path) -> sqlite3.Connection:
    """A read-only connection to a log (for export and tests while a server runs)."""
    path = Path(path)
    if not path.is_file():
        raise SessionLogError(f"{path}: no such session log")
    return sqlite3.connect(f"file:{path}?mode=ro", uri=True)
