"""A stand-in for a real arm: a plant in its own process, behind a socket, on its own clock.

Run by :mod:`tests.server.socket_arm` (``python socket_arm_device.py CONFIG_JSON``): it
builds the plant of the configuration (``mmteleop.robot_model.arm_plant.make_plant``), listens
on 127.0.0.1 (a free port, printed on the first line of stdout), serves one
connection and exits when it closes. Requests and replies are one JSON object per
line (docs/real_arm.md, "The test adapter").

Its clock is its own: every stamp it reports is ``tick * dt + offset_s`` plus a
seeded jitter uniform in ``[-jitter_s, jitter_s]`` (a device's clock read at its
control cycle), so the adapter has to estimate the offset as any party does.
"""

from __future__ import annotations

import json
import socket
import sys
from typing import Any

import numpy as np

from mmteleop.robot_model.arm_plant import ArmPlant, make_plant
from mmteleop.robot_model.controller import Gains
from mmteleop.robot_model.dynamics import Mismatch
from mmteleop.robot_model.plant import PlantConfig, PlantEngine


def plant_config(d: dict[str, Any]) -> PlantConfig:
    """The plant configuration sent by the adapter."""
    mismatch = Mismatch(**d["mismatch"])
    return PlantConfig(
        arm=d["arm"],
        dt=d["dt"],
        gravity=d["gravity"],
        gains=Gains(**d["gains"]),
        mismatch=mismatch,
        noise_q=d["noise_q"],
        noise_dq=d["noise_dq"],
        period_s=d["period_s"],
        tol_q=d["tol_q"],
        tol_v=d["tol_v"],
        seed=d["seed"],
        engine=PlantEngine(d["engine"]),
    )


class Device:
    """The plant and the device clock."""

    def __init__(self, spec: dict[str, Any]) -> None:
        self.plant: ArmPlant = make_plant(plant_config(spec["plant"]), spec.get("q0"))
        self.offset_s = float(spec["offset_s"])
        self.jitter_s = float(spec["jitter_s"])
        self.rng = np.random.default_rng(spec["clock_seed"])

    def stamp(self, tick: int) -> float:
        """The device clock's reading at ``tick`` (offset and jitter)."""
        jitter = self.rng.uniform(-self.jitter_s, self.jitter_s)
        return tick * self.plant.dt + self.offset_s + float(jitter)

    def state(self) -> dict[str, Any]:
        p = self.plant
        c = p.controller_state()
        return {
            "t_dev": self.stamp(p.tick),
            "ramp_end_dev": self.stamp(p.ramp_end_tick),
            "q": list(p.q),
            "dq": list(p.dq),
            "q_ref": list(c.q_ref),
            "dq_ref": list(c.dq_ref),
            "q_goal": list(c.q_goal),
            "w": list(c.w),
        }

    def handle(self, req: dict[str, Any]) -> dict[str, Any]:
        op, p = req["op"], self.plant
        if op == "hello":
            table = p.joint_table()
            joints = {"names": list(table.names), "lower": list(table.lower)}
            joints["upper"] = list(table.upper)
            joints["effort"] = None if table.effort is None else list(table.effort)
            return {"joints": joints, "dt": p.dt, **self.state()}
        if op == "sync":  # t2 and t3 of a four-stamp exchange, on the device clock
            t = self.stamp(p.tick)
            return {"t2": t, "t3": t}
        if op == "run":
            stable = p.run(int(req["n"]), stop_when_stable=bool(req["stop"]))
            return {"stable": stable, **self.state()}
        if op == "setpoint":
            p.apply_setpoint(np.asarray(req["q"], dtype=np.float64))
            return self.state()
        if op == "hold":
            p.hold()
            return self.state()
        if op == "measure":
            m = p.measure()
            return {
                "t_m_dev": self.stamp(p.tick),
                "q": list(m.q),
                "dq": list(m.dq),
                "q_ref": list(m.q_ref),
                "dq_ref": list(m.dq_ref),
                "q_goal": list(m.q_goal),
                "ramp_end_dev": self.stamp(p.ramp_end_tick),
                "w": list(m.w),
            }
        return {"error": f"unknown op {op!r}"}


def main() -> None:
    device = Device(json.loads(sys.argv[1]))
    with socket.create_server(("127.0.0.1", 0)) as server:
        print(server.getsockname()[1], flush=True)
        conn, _ = server.accept()
        with conn, conn.makefile("rw", encoding="utf-8") as f:
            for line in f:
                f.write(json.dumps(device.handle(json.loads(line))) + "\n")
                f.flush()


if __name__ == "__main__":
    main()
