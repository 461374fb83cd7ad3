"""A live Foxglove stream of the session (``mmteleop server --foxglove PORT``).

Theory of operation
-------------------
The stream serves what the session log records, as it is recorded: every row the
server appends to its log (:meth:`~mmteleop.server.live.sessionlog.SessionLog.append`) is also
handed to :meth:`FoxgloveStream.put`, which only puts it on a bounded queue. A
worker thread takes the rows off the queue, turns them into topics with
:class:`~mmteleop.server.live.log_channels.LogChannels` (the translation the MCAP export
uses: measured joint states and link frames, commands and their five stamps,
permission messages, roles, delay rows, refusals, e-stops, events) and logs them
into a Foxglove SDK context whose sink is the SDK's WebSocket server. So the event
loop that stamps and delivers messages pays for one ``put`` per row, and the JSON
decoding, forward kinematics and encoding happen beside it. If the worker falls
behind by more than :data:`QUEUE_ROWS` rows, new rows are dropped and counted
(``dropped``) rather than delaying the server.

The server is read-only: it advertises channels and nothing else (no client
publishing, parameters or services), and binds to ``127.0.0.1`` unless told
otherwise. Who may read it: the port is a front
(:class:`~mmteleop.server.live.foxglove_front.FoxgloveFront`) that refuses a handshake
whose ``Origin`` is not on the allow-list (``foxglove_origins``: loopback pages and
https://app.foxglove.dev by default) before anything reaches the SDK's server,
which listens behind it on another loopback port and speaks only TLS with a
certificate that only the front trusts (docs/security.md, "Foxglove stream").

What is not in the stream: the consoles' predicted-now ghosts and their errors.
The consoles compute those in their own processes and never send them to the
server; ``mmteleop export LOG --format mcap`` rebuilds them from the log
afterwards (docs/architecture.md, "Recordings").
"""

from __future__ import annotations

import contextlib
import queue
import threading

import foxglove

from mmteleop.errors import ConfigError
from mmteleop.recording import Channels
from mmteleop.scenarios.schema.config import Scenario
from mmteleop.server.live.foxglove_front import FoxgloveFront, OriginPolicy, ephemeral_tls
from mmteleop.server.live.log_channels import LogChannels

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
        policy: Which browser origins may connect (default: loopback pages and
            Foxglove's web app, :data:`~mmteleop.server.live.settings.FOXGLOVE_ORIGINS`).

    Raises:
        ConfigError: The WebSocket server cannot start (e.g. the port is in use).
    """

    def __init__(self, scenario: Scenario, host: str = "127.0.0.1", port: int = 8765,
                 policy: OriginPolicy | None = None) -> None:  # fmt: skip
        if policy is None:
            from mmteleop.server.live.settings import FOXGLOVE_ORIGINS

            policy = OriginPolicy.of(FOXGLOVE_ORIGINS)
        self.context = foxglove.Context()
        self.channels = Channels(self.context)
        self._rows = LogChannels(scenario, self.channels)
        cert, key = ephemeral_tls("127.0.0.1")
        try:  # the SDK's server, behind the front: loopback, TLS only
            self.server = foxglove.start_server(
                name=f"mmteleop {scenario.name}", host="127.0.0.1", port=0, context=self.context,
                capabilities=[], tls_cert=cert, tls_key=key,
            )  # fmt: skip
        except Exception as err:  # the SDK raises its own error types
            raise ConfigError(f"--foxglove {host}:{port}: cannot start the server: {err}") from None
        try:
            self.front = FoxgloveFront(host, port, int(self.server.port), cert, policy)
        except ConfigError:
            self.server.stop()
            raise
        self.dropped = 0
        self.failed = 0
        self._queue: queue.Queue[LogRowTuple | None] = queue.Queue(QUEUE_ROWS)
        self._thread = threading.Thread(target=self._work, name="mmteleop-foxglove", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        """The port clients connect to (the front's)."""
        return self.front.port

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
        self.front.stop()
        self.server.stop()
