"""The test adapter of the real-arm seam: an :class:`~mmteleop.robot_model.arm_plant.ArmPlant` whose
arm runs in another process behind a socket, on its own clock (docs/real_arm.md).

:class:`SocketArm` is what a driver over a vendor SDK looks like to the remote site:
every call becomes a request to the device (:mod:`tests.server.socket_arm_device`),
and the device's replies are stamped by the device's clock. The adapter estimates
that clock's offset as every party does (``mmteleop.timesync.OffsetEstimator``:
four-stamp exchanges, minimum-delay filter) and maps each device stamp to the
common time base, then to the plant's tick grid: a stamp lands on its tick while
the offset's error plus the clock's jitter stays under half a step.

The site runs the device in lock step: ``run`` asks the device to run that many
ticks and waits for the reply, so the adapter's own clock is the site's time
(``tick * dt``) and an exchange's round trip is zero on it.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from mmteleop.checks import FloatArray, readonly
from mmteleop.errors import ProtocolError
from mmteleop.robot_model.joint_check import JointTable
from mmteleop.robot_model.model import ArmModel, load_arm
from mmteleop.robot_model.plant import ControllerState, Measurement, PlantConfig
from mmteleop.timesync import OffsetEstimator

ROOT = Path(__file__).resolve().parents[2]
SYNC_EXCHANGES = 8  # exchanges at connection; one more with every run


class SocketArm:
    """An arm in another process (the seam's test adapter; module doc)."""

    def __init__(
        self,
        config: PlantConfig,
        *,
        offset_s: float,
        jitter_s: float,
        clock_seed: int = 0,
        q0: npt.ArrayLike | None = None,
    ) -> None:
        self.config = config
        self.arm: ArmModel = load_arm(config.arm)
        plant = asdict(config)
        plant["engine"] = config.engine.value
        spec = {
            "plant": plant,
            "offset_s": offset_s,
            "jitter_s": jitter_s,
            "clock_seed": clock_seed,
            "q0": None if q0 is None else list(np.asarray(q0, dtype=float)),
        }
        self.process = subprocess.Popen(
            [sys.executable, "-m", "tests.server.socket_arm_device", json.dumps(spec)],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.process.stdout is not None
        port = int(self.process.stdout.readline())
        self._sock = socket.create_connection(("127.0.0.1", port))
        self._io = self._sock.makefile("rw", encoding="utf-8")
        self.clock = OffsetEstimator(window=SYNC_EXCHANGES)
        self.tick = 0
        self.ramp_end_tick = 0
        hello = self._ask({"op": "hello"})
        j = hello["joints"]
        self._joints = JointTable.build(j["names"], j["lower"], j["upper"], j["effort"])
        if abs(hello["dt"] - config.dt) > 1e-12:
            raise ProtocolError(f"device step {hello['dt']} s, plant config {config.dt} s")
        for _ in range(SYNC_EXCHANGES):
            self._sync()
        self._take(hello)

    # -- the wire ------------------------------------------------------------------
    def _ask(self, req: dict[str, Any]) -> dict[str, Any]:
        self._io.write(json.dumps(req) + "\n")
        self._io.flush()
        reply: dict[str, Any] = json.loads(self._io.readline())
        if "error" in reply:
            raise ProtocolError(f"device: {reply['error']}")
        return reply

    def _sync(self) -> None:
        """One four-stamp exchange; the adapter's clock is the site's time."""
        t1 = self.tick * self.config.dt
        r = self._ask({"op": "sync"})
        self.clock.add_stamps(t1, r["t2"], r["t3"], t1)

    def _tick_of_device(self, t_dev: float) -> int:
        """The session tick of a device stamp (offset estimate, then the tick grid)."""
        return round(self.clock.to_local(t_dev) / self.config.dt)

    def _take(self, s: dict[str, Any]) -> None:
        self.tick = self._tick_of_device(s["t_dev"])
        self.ramp_end_tick = self._tick_of_device(s["ramp_end_dev"])
        self._q, self._dq = readonly(s["q"]), readonly(s["dq"])
        self._ctrl = (readonly(s["q_ref"]), readonly(s["dq_ref"]), readonly(s["q_goal"]))
        self._w = readonly(s["w"])

    def close(self) -> None:
        """Close the connection; the device process exits."""
        self._io.close()
        self._sock.close()
        self.process.wait(timeout=10)
        if self.process.stdout is not None:
            self.process.stdout.close()

    # -- ArmPlant --------------------------------------------------------------------
    @property
    def dt(self) -> float:
        return self.config.dt

    @property
    def t(self) -> float:
        return self.tick * self.config.dt

    @property
    def q(self) -> FloatArray:
        return self._q

    @property
    def dq(self) -> FloatArray:
        return self._dq

    def controller_state(self) -> ControllerState:
        q_ref, dq_ref, q_goal = self._ctrl
        return ControllerState(self.tick, q_ref, dq_ref, q_goal, self.ramp_end_tick, self._w)

    def apply_setpoint(self, goal: npt.ArrayLike) -> int:
        self._take(self._ask({"op": "setpoint", "q": list(np.asarray(goal, dtype=float))}))
        return self.ramp_end_tick

    def hold(self) -> None:
        self._take(self._ask({"op": "hold"}))

    def run(self, n_ticks: int, *, stop_when_stable: bool = False) -> bool:
        if n_ticks <= 0:
            return False
        r = self._ask({"op": "run", "n": n_ticks, "stop": stop_when_stable})
        self._take(r)
        self._sync()
        return bool(r["stable"])

    def advance_to(self, t: float) -> None:
        self.run(self.tick_of(t) - self.tick)

    def tick_of(self, t: float) -> int:
        return int(np.floor(t / self.config.dt + 1e-9))

    def measure(self) -> Measurement:
        r = self._ask({"op": "measure"})
        dt = self.config.dt
        return Measurement(
            t_m=self._tick_of_device(r["t_m_dev"]) * dt,
            q=readonly(r["q"]),
            dq=readonly(r["dq"]),
            q_ref=readonly(r["q_ref"]),
            dq_ref=readonly(r["dq_ref"]),
            q_goal=readonly(r["q_goal"]),
            t_ramp_end=self._tick_of_device(r["ramp_end_dev"]) * dt,
            w=readonly(r["w"]),
        )

    def joint_table(self) -> JointTable:
        return self._joints
