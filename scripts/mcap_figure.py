"""Plot an exported session from its ``.mcap`` file, the way Foxglove's plot panel would.

Reads the file back with the ``mcap`` reader (nothing else: the joint states are
decoded by :func:`mmteleop.recording.read_joint_states`) and draws two panels: the
joint that moved most, measured (``/<arm>/joint_states``) against each console's
predicted-now ghost (``/<console>/ghost/joint_states``), and each console's
prediction error with the naive baseline (``/<console>/error``). Used for the
README's figure (docs/img/mcap_plot.png)::

    .venv/bin/python scripts/mcap_figure.py session.mcap docs/img/mcap_plot.png
"""

from __future__ import annotations

import argparse
import json
import math
import re
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from mcap.reader import make_reader

from mmteleop.recording import read_joint_states

JOINTS = re.compile(r"^/(\w+)/joint_states$")
GHOST = re.compile(r"^/(\w+)/ghost/joint_states$")
ERROR = re.compile(r"^/(\w+)/error$")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mcap", type=Path)
    ap.add_argument("png", type=Path)
    ap.add_argument("--arm", default=None, help="Arm id (default: the first).")
    args = ap.parse_args()

    q: dict[str, list[tuple[float, list[float]]]] = defaultdict(list)  # topic -> (t, q)
    err: dict[str, list[tuple[float, float | None, float | None]]] = defaultdict(list)
    with args.mcap.open("rb") as fh:
        for _, channel, message in make_reader(fh).iter_messages():
            topic, t = channel.topic, message.log_time * 1e-9
            if JOINTS.match(topic) or GHOST.match(topic):
                q[topic].append((t, read_joint_states(message.data)[2]))
            elif m := ERROR.match(topic):
                e = json.loads(message.data)
                err[m.group(1)].append((t, e["e_abs_mdeg"], e["naive_e_abs_mdeg"]))
    arms = sorted(m.group(1) for t in q if (m := JOINTS.match(t)))
    if not arms:
        raise SystemExit(f"{args.mcap}: no /<arm>/joint_states topic")
    arm = args.arm or arms[0]
    meas_t = np.array([t for t, _ in q[f"/{arm}/joint_states"]])
    meas_q = np.degrees(np.array([v for _, v in q[f"/{arm}/joint_states"]]))
    j = int(np.argmax(meas_q.max(axis=0) - meas_q.min(axis=0)))

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    ax1.plot(meas_t, meas_q[:, j], color="0.2", lw=2.0, label=f"/{arm}/joint_states (measured)")
    for topic in sorted(t for t in q if GHOST.match(t)):
        rows = q[topic]
        ax1.plot([t for t, _ in rows], [math.degrees(v[j]) for _, v in rows], lw=1.0,
                 label=topic + " (predicted now)")  # fmt: skip
    ax1.set_ylabel(f"joint {j} [deg]")
    ax1.legend(fontsize=8, loc="best")
    for c, rows in sorted(err.items()):
        (line,) = ax2.plot([r[0] for r in rows], [np.nan if r[1] is None else r[1] for r in rows],
                           lw=1.0, label=f"/{c}/error.e_abs_mdeg")  # fmt: skip
        ax2.plot([r[0] for r in rows], [np.nan if r[2] is None else r[2] for r in rows], lw=0.8,
                 ls=":", color=line.get_color(), label=f"/{c}/error.naive_e_abs_mdeg")  # fmt: skip
    ax2.set_yscale("log")
    ax2.set_ylabel("|error| [mdeg], mean over joints")
    ax2.set_xlabel("session time [s] (MCAP log time)")
    ax2.legend(fontsize=7, ncol=2, loc="best")
    fig.suptitle(f"{args.mcap.name}: read back with the mcap reader, drawn with matplotlib")
    fig.tight_layout()
    args.png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.png, dpi=110)
    print(f"{args.png}: joint {j} of {arm}; {sum(len(v) for v in q.values())} joint states")


if __name__ == "__main__":
    main()
