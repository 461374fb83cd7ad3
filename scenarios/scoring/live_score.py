"""Score a live session from its session log (``mmteleop score LOG``).

Theory of operation
-------------------
The live server logs every message it delivers to a console (``out`` rows, at the
delivery time), every message a console sent (``in`` rows) and every state sample
its hosted arms took (``sample`` rows, with the sample's stamp ``t_m``); see
:mod:`mmteleop.server.live.sessionlog`. That is enough to rebuild, console by console,
what each console's prediction was: :func:`replay_log` feeds, per console, a
:class:`~mmteleop.robot_model.predictor.FastPredictor` built from the scenario's plant
config of the console's object with exactly what that console received, in the
order and at the times it received it, the way
:class:`~mmteleop.console.agent.agent.ConsoleAgent` does:

* group tables delivered to it (its group and object; every queued setpoint after
  a sub-task switch is forgotten), and ``Released`` answers about itself (the same);
* state samples delivered to it: the predictor re-anchors on each
  (:func:`~mmteleop.robot_model.samples.measurement_of`), the naive baseline is the last one;
* shared (fused) command sequences from its group's primary: they replace its own
  setpoints of the same ticks (``("own", k)`` -> ``("fused", k)``);
* its own command sequences, from their ``in`` rows (or refused-input rows: the
  console had planned them anyway), at the time stamped on the commands (``t_s``,
  when the console planned them): an auxiliary's or a Type 2 console's own
  setpoints; a primary's fused sequences replace its own setpoints;
* rejections delivered to it: the rejected ticks are removed.

A console is scored only while its socket is connected (the log's ``connect`` and
``disconnect`` events): a console that has gone shows no ghost, and the arm drops
a vanished console's queue, which no replay of what it received can know.

A shadow predictor fed only the console's own sequences (never the shared ones)
is the no-sharing baseline. On a fixed grid (default every 0.25 s, a multiple of
the sample period, starting at the first sample stamp so grid times are sample
stamps) each console's predicted-now, naive and no-sharing angles go into a
:class:`~mmteleop.scenarios.schema.trace.Trace`, which
:func:`~mmteleop.scenarios.scoring.metrics.compute_metrics` scores like a virtual-time run. The
paper-style ``E_arrival`` (the prediction a console held for ``t_m`` when the measurement of ``t_m``
arrived) comes with it.

What the log does not have, and what stands in for it:

* **No ground truth.** The log holds the arm's *measured* states, not the true
  plant state, so the "truth" scored against is the measured samples (at the grid
  times, which are sample stamps; interpolated between stamps for a second arm
  whose stamps differ). Measured values include the scenario's sensor noise
  (``noise_q``, 2e-5 rad std by default), which adds a floor of about
  ``0.8 * noise_q`` to every absolute error (~1 mdeg at the default).
* **Which sample a delivery carried.** Sample deliveries are logged without a
  body, so the k-th delivery of object ``g`` to console ``c`` in a server run is
  paired with the k-th sample of ``g`` emitted to ``c`` in that run (lost ones
  taken out). Exact on links that do not reorder or duplicate; where the emulated
  delay reorders samples the console is credited with the k-th oldest sample
  rather than the newest of the k it had (conservative); duplicating links make
  the pairing drift (a note says so).
* **A primary's own plan.** A primary keeps its own setpoints until it fuses them;
  only the fused sequences leave it, so its replay (and its no-sharing shadow)
  knows its plan from the moment the fused sequence went out.
* **Counters.** ``sent``: commands in the console's own sequences; ``fused``:
  commands of its fused sequences with two or more contributors (sequence-level
  ``fused_from``, so an upper bound per tick); ``rejected`` / ``late``: rejections
  delivered to it (``late`` ones for ``late``); a primary's count of late
  auxiliary setpoints is not in the log.
* ``R`` uses the delay rows each console reported to the node (its estimator's
  values, not the running mean the virtual-time runner records).
"""

from __future__ import annotations

import json
import math
import sqlite3
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.checks import FloatArray
from mmteleop.console.agent.book import Basis
from mmteleop.errors import ConfigError, MMTeleopError
from mmteleop.messages import (
    CommandSequence,
    DelayRow,
    Grant,
    GroupTable,
    Rejection,
    Released,
    StateSample,
    decode,
)
from mmteleop.scenarios.schema.config import (
    Scenario,
    load_scenario,
    parse_scenario,
    resolve_scenario,
)
from mmteleop.scenarios.schema.looping import unrolled
from mmteleop.scenarios.schema.trace import Trace
from mmteleop.scenarios.schema.trace_frozen import RAD_TO_MDEG, FrozenTrace
from mmteleop.scenarios.scoring.metrics import RunMetrics, compute_metrics
from mmteleop.scenarios.scoring.metrics_io import write_metrics
from mmteleop.scenarios.scoring.replay_console import ConsoleReplay
from mmteleop.server.live.sessionlog import SessionLogError, open_readonly

__all__ = [
    "DEFAULT_RECORD_PERIOD_S",
    "LiveReplay",
    "replay_log",
    "write_score",
]

DEFAULT_RECORD_PERIOD_S = 0.25
"""Grid of the scored samples [s] (rounded to a multiple of the sample period)."""

_EVENT, _RECORD = 0, 1  # at equal times, what arrived is handled before the grid sample


@dataclass(frozen=True)
class LiveReplay:
    """A scored live session.

    Attributes:
        scenario: The scenario the session ran.
        trace: The rebuilt trace (truth = measured samples, see the module docstring).
        metrics: ``compute_metrics`` of the trace.
        arrival: Console -> paper-style ``E_arrival_{signed,abs,p}_mdeg`` (None if none).
        notes: What the scorer had to approximate for this log.
        basis: Console -> ``(t, basis)`` at each grid time the console was in a group:
            what its ghost rested on (:class:`~mmteleop.console.agent.book.Basis`).
    """

    scenario: Scenario
    trace: FrozenTrace
    metrics: RunMetrics
    arrival: dict[str, dict[str, float | None]]
    notes: tuple[str, ...]
    basis: dict[str, list[tuple[float, Basis]]] = field(default_factory=dict)


# -- reading the log ------------------------------------------------------------------------------
def _scenario_of(db: sqlite3.Connection, scenario: Scenario | str | Path | None) -> Scenario:
    row = db.execute("SELECT value FROM session WHERE key = 'scenario'").fetchone()
    name = None if row is None else str(row[0])
    stored = db.execute("SELECT value FROM session WHERE key = 'scenario_json'").fetchone()
    if isinstance(scenario, Scenario):
        sc = scenario
    elif scenario is not None:
        sc = load_scenario(resolve_scenario(scenario))
    elif stored is not None:  # the scenario the server ran, as it stored it in the log
        try:
            sc = parse_scenario(json.loads(stored[0]), source="the log's scenario_json")
        except ValueError as err:
            raise ConfigError(
                f"the log's stored scenario cannot be read ({err}); pass its file (--scenario FILE)"
            ) from None
    elif name is None:
        raise ConfigError("the log names no scenario; pass the scenario file (--scenario FILE)")
    else:
        try:
            sc = load_scenario(resolve_scenario(name))
        except ConfigError:
            raise ConfigError(
                f"the log's scenario {name!r} is not a shipped scenario; pass its file "
                "(--scenario FILE)"
            ) from None
    if name is not None and sc.name != name:
        raise ConfigError(f"the log is of scenario {name!r}, not {sc.name!r}")
    return sc


def _command_in_raw(body: str | None) -> CommandSequence | None:
    """The command sequence inside a refused-input row, if it is a well-formed one."""
    if not body:
        return None
    try:
        raw = json.loads(body).get("raw")
        frame = json.loads(raw) if isinstance(raw, str) else None
        msg = frame.get("msg") if isinstance(frame, dict) else None
        if not isinstance(msg, dict) or msg.get("kind") != "command_sequence":
            return None
        seq = decode(json.dumps(msg))
    except (ValueError, TypeError, AttributeError, MMTeleopError):
        return None
    return seq if isinstance(seq, CommandSequence) else None


def _cmd_time(row_t: float, seq: CommandSequence) -> float:
    stamps = [c.t_s for c in seq.commands if c.t_s is not None and math.isfinite(c.t_s)]
    return min(row_t, min(stamps)) if stamps else row_t


def _interp(t: FloatArray, stamps: FloatArray, q: FloatArray) -> FloatArray:
    return np.column_stack([np.interp(t, stamps, q[:, j]) for j in range(q.shape[1])])


def replay_log(
    path: str | Path,
    scenario: Scenario | str | Path | None = None,
    *,
    record_period_s: float = DEFAULT_RECORD_PERIOD_S,
    warmup_s: float = 0.0,
) -> LiveReplay:
    """Rebuild every console's prediction from a session log and score it.

    Args:
        path: The session log (SQLite; may belong to a running server).
        scenario: The scenario (object, file or shipped name); default: the one the
            server stored in the log (``scenario_json``; a repeating one unrolled to
            the log's end), else the shipped one the log names (older logs).
        record_period_s: Grid of the scored samples [s].
        warmup_s: Passed to :func:`~mmteleop.scenarios.scoring.metrics.compute_metrics`.

    Raises:
        SessionLogError: No such log, or no state samples in it.
        ConfigError: The scenario cannot be found or does not match the log.
    """
    db = open_readonly(path)
    try:
        sc = _scenario_of(db, scenario)
        rows = db.execute(
            "SELECT id, t, run, dir, src, dst, kind, body FROM events WHERE "
            "(dir IN ('in', 'out', 'drop') AND kind IN ('state_sample', 'command_sequence', "
            "'group_table', 'released', 'grant', 'rejection', 'delay_row')) "
            "OR dir = 'sample' OR (dir = 'event' AND kind IN ('lost', 'connect', 'disconnect')) "
            "OR (dir = 'reject' AND body LIKE '%command_sequence%') ORDER BY id"
        ).fetchall()
        last_t = db.execute("SELECT MAX(t) FROM events").fetchone()[0]
    except sqlite3.Error as err:
        raise SessionLogError(f"{path}: cannot read the session log: {err}") from None
    finally:
        db.close()
    return _replay(sc, rows, last_t, record_period_s, warmup_s)


def _replay(
    sc: Scenario,
    rows: list[tuple[Any, ...]],
    last_t: float | None,
    record_period_s: float,
    warmup_s: float,
) -> LiveReplay:
    m = sc.method
    consoles, objects = sc.console_ids, sc.object_ids
    plants = {o: sc.plant_config(o) for o in objects}
    notes: list[str] = [
        "scored against the measured state samples (the log has no ground truth): "
        "errors include the sensor noise"
    ]
    # 1. State samples: what each arm emitted, and which emission each delivery carried.
    emitted: dict[str, list[tuple[int, int, float, StateSample]]] = defaultdict(list)
    lost: dict[tuple[int, str, str], list[int]] = defaultdict(list)
    delivered: dict[tuple[int, str, str], list[tuple[int, float, str, str | None]]]
    delivered = defaultdict(list)
    # (t, prio, id, console, what, x, peer): peer is the sender of a received message,
    # the destination of one the console sent.
    events: list[tuple[float, int, int, str, str, Any, str]] = []
    for rid, t, run, d, src, dst, kind, body in rows:
        if d == "sample":
            s = decode(body)
            if isinstance(s, StateSample):
                emitted[s.object_id].append((rid, run, t, s))
        elif d == "event":
            if src in objects and dst in consoles and '"state_sample"' in (body or ""):
                lost[(run, src, dst)].append(rid)
            elif src in consoles and kind in ("connect", "disconnect"):
                events.append((t, _EVENT, rid, src, kind, None, ""))
        elif d in ("out", "drop") and kind == "state_sample":
            if src in objects and dst in consoles:
                delivered[(run, src, dst)].append((rid, t, d, body))
        elif d == "out" and dst in consoles and body:
            events.append((t, _EVENT, rid, dst, "recv", decode(body), src))
        elif d == "in" and src in consoles and body:
            msg = decode(body)
            if isinstance(msg, CommandSequence) and msg.origin == src:
                events.append((_cmd_time(t, msg), _EVENT, rid, src, "own", msg, dst))
            elif isinstance(msg, DelayRow):
                events.append((t, _EVENT, rid, src, "delays", msg, dst))
        elif d == "reject" and src in consoles:
            seq = _command_in_raw(body)
            if seq is not None and seq.origin == src:
                events.append((_cmd_time(t, seq), _EVENT, rid, src, "own", seq, dst))
    if not emitted:
        raise SessionLogError("the log has no state samples: nothing to score")
    for (run, obj, cid), dels in delivered.items():
        pool = [e for e in emitted[obj] if e[1] == run]
        for lid in lost.get((run, obj, cid), []):
            before = [i for i, e in enumerate(pool) if e[0] < lid]
            if before:
                pool.pop(before[-1])
        for (rid, t, d, body), (_, _, _, s) in zip(dels, pool, strict=False):
            if d == "out":
                msg = decode(body) if body else s
                events.append((t, _EVENT, rid, cid, "recv", msg, obj))
        if len(dels) > len(pool):
            notes.append(f"{obj}->{cid}: more sample deliveries than samples (duplicates?)")
    links = sc.link_table()
    dup = [f"{o}->{c}" for o in objects for c in consoles if links.spec(o, c).duplicate > 0]
    if dup:
        notes.append("links duplicate samples, so the sample pairing is approximate: "
                     + ", ".join(dup))  # fmt: skip

    # 2. The grid and the truth (measured samples).
    truth: dict[str, tuple[FloatArray, FloatArray]] = {}
    for obj in objects:
        by_t = {round(s.t_m, 9): s for _, _, _, s in emitted.get(obj, [])}
        if not by_t:
            raise SessionLogError(f"the log has no state samples of {obj!r}: nothing to score")
        stamps = np.array(sorted(by_t))
        truth[obj] = (stamps, np.array([by_t[k].q for k in sorted(by_t)], dtype=np.float64))
    dt = m.sample_period_s * max(1, round(record_period_s / m.sample_period_s))
    t0 = min(float(v[0][0]) for v in truth.values())
    t1 = min(float(v[0][-1]) for v in truth.values())
    grid: FloatArray = t0 + dt * np.arange(math.floor((t1 - t0) / dt + 1e-9) + 1, dtype=np.float64)
    q_true = {obj: _interp(grid, *truth[obj]) for obj in objects}
    for k, t in enumerate(grid.tolist()):
        events.append((t, _RECORD, k, "", "record", None, ""))
    events.sort(key=lambda e: (e[0], e[1], e[2]))

    # 3. Replay.
    duration = max(float(last_t or grid[-1]), float(grid[-1]))
    sc = unrolled(sc, duration)  # a repeating scenario's windows up to the log's end
    trace = Trace(sc.name, sc.seed, duration, consoles, objects)
    starts = sorted(t for st in sc.subtasks for t in st.starts)
    trace.set_periods(
        [(st.t_start, st.t_end, (st.primaries or {}).get(objects[0])) for st in sc.subtasks],
        starts,
    )
    reps = {c: ConsoleReplay(c, plants, m.command_period_s) for c in consoles}
    bases: dict[str, list[tuple[float, Basis]]] = {c: [] for c in consoles}
    connected: set[str] = set()  # a console's ghost is scored only while it is connected
    for t, _, k, cid, what, x, peer in events:
        if what == "record":
            samples = {
                c: cs for c, r in reps.items() if c in connected and (cs := r.sample(t)) is not None
            }
            trace.add_sample(t, {o: q_true[o][k] for o in objects}, samples)
            for c, r in reps.items():
                if (b := r.basis(t)) is not None:
                    bases[c].append((t, b))
            continue
        if what == "connect":
            connected.add(cid)
            continue
        if what == "disconnect":
            connected.discard(cid)
            continue
        rep = reps[cid]
        if what == "own":
            rep.on_own_commands(x, t, direct=peer in objects)
        elif what == "delays":
            d = rep.delays(x)
            if d is not None:
                trace.add_delay(cid, t, *d)
        elif isinstance(x, StateSample):
            rep.on_sample(x, t)
        elif isinstance(x, CommandSequence):
            rep.on_received_commands(x, peer, t)
        elif isinstance(x, GroupTable):
            rep.on_table(x, t)
        elif isinstance(x, Grant | Released):
            rep.on_answer(x, t)
        elif isinstance(x, Rejection):
            rep.on_rejection(x, t)
    for c, r in reps.items():
        for name in ("sent", "rejected", "fused", "late"):
            trace.add_count(c, name, r.counts[name])
        if r.skipped:
            notes.append(f"{c}: {r.skipped} setpoints outside the arm's limits left out")
    frozen = trace.freeze()
    metrics = compute_metrics(frozen, warmup_s=warmup_s)
    arrival = {c: _arrival(r.arrivals, frozen.t_s[0] + warmup_s) for c, r in reps.items()}
    return LiveReplay(sc, frozen, metrics, arrival, tuple(notes), bases)


def _arrival(rows: Iterable[tuple[float, float, float]], t_from: float) -> dict[str, float | None]:
    a = np.array([r for r in rows if r[0] >= t_from]).reshape(-1, 3)
    if not len(a):
        return dict.fromkeys(("E_arrival_signed_mdeg", "E_arrival_abs_mdeg", "E_arrival_p_mdeg"))
    return {
        "E_arrival_signed_mdeg": float(a[:, 1].mean() * RAD_TO_MDEG),
        "E_arrival_abs_mdeg": float(a[:, 2].mean() * RAD_TO_MDEG),
        "E_arrival_p_mdeg": float(a[:, 2].max() * RAD_TO_MDEG),
    }


def write_score(replay: LiveReplay, out_dir: str | Path) -> tuple[Path, ...]:
    """Write ``metrics.json`` (with ``E_arrival_*``, ``truth`` and ``notes``), ``metrics.csv``
    and ``errors.csv`` into ``out_dir``; returns the files."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    json_path, csv_path = write_metrics(replay.metrics, out)
    data: dict[str, Any] = json.loads(json_path.read_text())
    for row in data["consoles"]:
        row.update(replay.arrival.get(row["console"], {}))
    data["source"] = "live session log"
    data["truth"] = "measured state samples (sensor noise included)"
    data["notes"] = list(replay.notes)
    json_path.write_text(json.dumps(data, indent=2))
    return json_path, csv_path, replay.trace.errors_csv(out / "errors.csv")
