"""A live Foxglove stream of the session (``mmteleop server --foxglove PORT``).

Theory of operation
-------------------
The stream serves what the session log records, as it is recorded: every row the
server appends to its log (:meth:`~server.live.sessionlog.SessionLog.append`) is also
handed to :meth:`FoxgloveStream.put`, which only puts it on a bounded queue. A
worker thread takes the rows off the queue, turns them into topics with
:class:`~server.live.log_channels.LogChannels` (the translation the MCAP export
uses: measured joint states and link frames, commands and their five stamps,
permission messages, roles, delay rows, refusals, e-stops, events) and logs them
into a Foxglove SDK context whose sink is the SDK's WebSocket server. So the event
loop that stamps and delivers messages pays for one ``put`` per row, and the JSON
decoding, forward kinematics and encoding happen beside it. If the worker falls
behind by more than :data:`QUEUE_ROWS` rows, new rows are dropped and counted
(``dropped``) rather than delaying the server.

The server is read-only: it advertises channels and nothing else (no client
publishing, parameters or services), and binds to ``127.0.0.1`` unless told
otherwise. What is not in the stream: the consoles' predicted-now ghosts and their
errors. The consoles compute those in their own processes and never send them to
the server; ``mmteleop export LOG --format mcap`` rebuilds them from the log
afterwards (docs/architecture.md, "Recordings").
"""

from __future__ import annotations

import contextlib
import queue
import threading

import foxglove

from mmteleop.errors import ConfigError
from mmteleop.recording import Channels
from scenarios.config import Scenario
from server.live.log_channels import LogChannels

__all__ = ["QUEUE_ROWS", "FoxgloveStream", "LogRowTuple"]

QUEUE_ROWS = 50_000
"""Most rows waiting for the worker; more are dropped (and counted)."""

LogRowTuple = tuple[float, str, str | None, str | None, str | None, str | None]
"""``(t, dir, src, dst, kind, body)`` of one session-log row."""


class FoxgloveStream:
    """The Foxglove WebSocket server of one server run, fed with session-log rows.

    Args:
        scenario: The session's scenario (its arms and parties).
        host: Bind address (loopback by default).
        port: TCP port (0: any free port; see :attr:`port`).

    Raises:
        ConfigError: The WebSocket server cannot start (e.g. the port is in use).
    """

    def __init__(self, scenario: Scenario, host: str = "127.0.0.1", port: int = 8765) -> None:
        self.context = foxglove.Context()
        self.channels = Channels(self.context)
        self._rows = LogChannels(scenario, self.channels)
        try:
            self.server = foxglove.start_server(
                name=f"mmteleop {scenario.name}", host=host, port=port, context=self.context,
                capabilities=[],
            )  # fmt: skip
        except Exception as err:  # the SDK raises its own error types
            raise ConfigError(f"--foxglove {host}:{port}: cannot start the server: {err}") from None
        self.dropped = 0
        self.failed = 0
        self._queue: queue.Queue[LogRowTuple | None] = queue.Queue(QUEUE_ROWS)
        self._thread = threading.Thread(target=self._work, name="mmteleop-foxglove", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        """The port the WebSocket server listens on."""
        return int(self.server.port)

    def put(self, row: LogRowTuple) -> None:
        """Queue one log row (cheap: called on the event loop for every row)."""
        try:
            self._queue.put_nowait(row)
        except queue.Full:
            self.dropped += 1

    def _work(self) -> None:
        while True:
            row = self._queue.get()
            if row is None:
                return
            try:
                self._rows.row(*row)
            except Exception:  # a row it cannot draw must not end the stream
                self.failed += 1

    def stop(self) -> None:
        """Serve what is queued, then stop the worker and the WebSocket server."""
        with contextlib.suppress(queue.Full):
            self._queue.put(None, timeout=5.0)
        self._thread.join(10.0)
        self.server.stop()
