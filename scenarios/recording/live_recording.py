"""A live session log as a Foxglove recording (``mmteleop export LOG --format mcap``,
``mmteleop score LOG --mcap FILE``).

Two sources go into the file (topics: :mod:`mmteleop.recording`):

* **The log itself**, row by row through :class:`~mmteleop.server.live.log_channels.LogChannels`
  (the same translation the live stream, ``mmteleop server --foxglove``, uses): every
  arm's measured joint states and link frames at each sample stamp; the command
  sequences sent to the arms and each setpoint's five stamps; requests, grants,
  denies, queued answers, releases and permissions; role announcements; the delay
  rows the consoles reported; refusals; e-stops and resets; the other session events.
* **What the log does not hold**, rebuilt by
  :func:`~mmteleop.scenarios.scoring.live_score.replay_log` the way ``mmteleop score`` rebuilds it:
  each console's predicted-now ghost (joint states and link frames), its prediction error against
  the measured samples (sensor noise included), what the ghost rested on
  (``/<console>/ghost/basis``: known commands, own plan, hold) and its delay estimates for its
  group. The console processes never send their ghost to the server, so these are the replay's, on
  the replay's grid (the sample period for an export, ``--period`` for ``score``).
"""

from __future__ import annotations

import math
import sqlite3
from pathlib import Path

import numpy as np

from mmteleop.recording import GHOST_RGBA, Recording
from mmteleop.scenarios.recording.run_recording import RecordingSummary
from mmteleop.scenarios.schema.config import Scenario
from mmteleop.scenarios.schema.trace_frozen import RAD_TO_MDEG
from mmteleop.scenarios.scoring.live_score import LiveReplay, replay_log
from mmteleop.server.live.log_channels import LogChannels
from mmteleop.server.live.sessionlog import SessionLogError, open_readonly

__all__ = ["write_log_mcap"]


def write_log_mcap(
    log: str | Path,
    path: str | Path,
    scenario: Scenario | str | Path | None = None,
    *,
    replay: LiveReplay | None = None,
) -> RecordingSummary:
    """Write the session ``log`` as an ``.mcap`` file at ``path``.

    Args:
        log: The session log (SQLite; may belong to a running server).
        path: The file to write (replaced if it exists).
        scenario: As for :func:`~mmteleop.scenarios.scoring.live_score.replay_log` (default: the one
        the
            log names).
        replay: The log's replay, if already made (``score``); default: one on the
            scenario's sample period.

    Raises:
        SessionLogError: No such log, not a session log, or no state samples in it.
        ConfigError: The scenario cannot be found or does not match the log.
    """
    log = Path(log)
    if replay is None:
        # The grid is rounded to a multiple of the sample period, at least one: 0 gives
        # the ghost at every sample period, like the measured arm.
        replay = replay_log(log, scenario, record_period_s=0.0)
    sc = replay.scenario
    db = open_readonly(log)
    try:
        runs = db.execute("SELECT value FROM session WHERE key = 'runs'").fetchone()
        rows = db.execute("SELECT t, dir, src, dst, kind, body FROM events ORDER BY id").fetchall()
    except sqlite3.Error as err:
        raise SessionLogError(f"{log}: cannot read the session log: {err}") from None
    finally:
        db.close()
    meta = {"source": "live session log", "log": log.name, "scenario": sc.name,
            "server_runs": str(runs[0]) if runs else "?",
            "ghost": "replayed from the log (mmteleop score)"}  # fmt: skip
    with Recording(path, meta) as rec:
        channels = LogChannels(sc, rec)
        for t, d, src, dst, kind, body in rows:
            channels.row(t, d, src, dst, kind, body)
        _replayed(rec, channels, replay)
        counts = dict(rec.counts)
    return RecordingSummary(Path(path), counts)


def _replayed(rec: Recording, channels: LogChannels, replay: LiveReplay) -> None:
    """Each console's ghost, error, ghost basis and delay estimates from the replay."""
    trace = replay.trace
    t_s = np.asarray(trace.t_s).tolist()
    for c in trace.consoles:
        ct = trace.console(c)
        for i, t in enumerate(t_s):
            k = int(ct.object_idx[i])
            if k < 0:
                continue
            g = trace.objects[k]
            q_hat = np.asarray(ct.q_hat_rad[i])
            nq = channels.drawing.arms[g].nq
            if not np.isfinite(q_hat[:nq]).all():
                continue
            channels.drawing.draw(rec, t, g, f"{c}/ghost", q_hat.tolist(), GHOST_RGBA,
                                  topic=f"/{c}/ghost/joint_states")  # fmt: skip
            rec.event(t, f"/{c}/error", {
                "object": g,
                "e_signed_mdeg": _mdeg(ct.err_rad[i]),
                "e_abs_mdeg": _mdeg(ct.err_abs_rad[i]),
                "naive_e_abs_mdeg": _mdeg(ct.err_naive_abs_rad[i]),
                "noshare_e_abs_mdeg": _mdeg(ct.err_noshare_abs_rad[i]),
            })  # fmt: skip
        for t, b in replay.basis.get(c, ()):
            ahead = (b.known_until_s - t) if b.known_until_s is not None else None
            rec.event(t, f"/{c}/ghost/basis", {"basis": b.kind.value, "known_ahead_s": ahead,
                                               "since_s": b.since_s})  # fmt: skip
        for j, t in enumerate(np.asarray(ct.delay_t_s).tolist()):
            tc = float(ct.tau_c_mean_s[j])
            delays = {"tau_u_s": float(ct.tau_u_s[j]), "tau_d_s": float(ct.tau_d_s[j]),
                      "tau_c_mean_s": tc if math.isfinite(tc) else None}  # fmt: skip
            rec.event(t, f"/{c}/delays", delays)


def _mdeg(v: float) -> float | None:
    x = float(v)
    return x * RAD_TO_MDEG if math.isfinite(x) else None
