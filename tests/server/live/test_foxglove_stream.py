"""The live Foxglove stream (``mmteleop server --foxglove PORT``,
``server/live/foxglove_stream.py``): a real server process, a plain WebSocket client
speaking the Foxglove protocol on loopback."""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import websockets

from mmteleop.recording import read_joint_states
from mmteleop.server.live.process import ServerProcess, free_port
from tests.server.live.conftest import SCENARIO

SUBPROTOCOL = "foxglove.sdk.v1"  # what foxglove-sdk 0.30's server selects


async def _watch(port: int, srv: ServerProcess) -> tuple[dict[str, Any], dict[str, Any], bytes]:
    """serverInfo, the advertised channels by topic once the ones wanted are there, and
    one message of /g1/joint_states after subscribing to it."""
    wanted = {"/g1/joint_states", "/tf", "/scene", "/permission", "/estop"}
    channels: dict[str, Any] = {}
    info: dict[str, Any] = {}
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL]) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        info = json.loads(await asyncio.wait_for(ws.recv(), 10))
        # Something for the permission and e-stop topics to carry.
        async with httpx.AsyncClient(base_url=srv.url, timeout=5) as http:
            r = await http.post("/consoles/c1/request", headers=srv.headers("c1"))
            assert r.status_code == 202, r.text
            r = await http.post("/safety/estop", json={"reason": "t"}, headers=srv.headers("c2"))
            assert r.status_code == 200, r.text
        end = time.monotonic() + 20
        sample = b""
        subscribed = False
        while time.monotonic() < end and not (wanted <= set(channels) and sample):
            try:
                frame = await asyncio.wait_for(ws.recv(), 1)
            except TimeoutError:
                continue
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            elif frame[0] == 1:  # message data: op, subscription id, log time, payload
                sub, _ = struct.unpack_from("<IQ", frame, 1)
                if sub == 7:
                    sample = bytes(frame[13:])
            if not subscribed and "/g1/joint_states" in channels:
                sid = channels["/g1/joint_states"]["id"]
                sub_msg = {"op": "subscribe", "subscriptions": [{"id": 7, "channelId": sid}]}
                await ws.send(json.dumps(sub_msg))
                subscribed = True
    return info, channels, sample


def test_stream_advertises_the_session_read_only(tmp_path: Path) -> None:
    """The server info offers no capability (read-only: no publishing, parameters or
    services); the channels are the export's, with Foxglove's schemas; a subscribed
    client gets the arm's measured joint states."""
    port = free_port()
    srv = ServerProcess(SCENARIO, tmp_path / "s.sqlite", "--foxglove", str(port))
    try:
        assert f"Foxglove (read-only): ws://127.0.0.1:{port}" in srv.stderr.read_text()
        info, channels, sample = asyncio.run(_watch(port, srv))
    finally:
        srv.stop()
    assert info["op"] == "serverInfo" and info["capabilities"] == []
    assert channels["/g1/joint_states"]["schemaName"] == "foxglove.JointStates"
    assert channels["/g1/joint_states"]["encoding"] == "protobuf"
    assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
    assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
    for topic in ("/permission", "/estop"):
        assert channels[topic]["encoding"] == "json"
        assert json.loads(channels[topic]["schema"])["type"] == "object"
    t_ns, names, q = read_joint_states(sample)
    assert len(names) == len(q) == 7 and t_ns > 0


def test_stream_port_in_use_is_named(tmp_path: Path) -> None:
    """A --foxglove port that is taken stops the server with an error naming it."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        taken = s.getsockname()[1]
        log = tmp_path / "s.sqlite"
        cmd = [sys.executable, "-m", "mmteleop.cli", "server", str(SCENARIO), "--port",
               str(free_port()), "--log", str(log), "--foxglove", str(taken)]  # fmt: skip
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode != 0
    assert f"--foxglove 127.0.0.1:{taken}: cannot start the server" in done.stderr
