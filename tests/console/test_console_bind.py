"""A console page never serves beyond loopback unless asked to (issue 12, item 9)."""

from __future__ import annotations

from pathlib import Path

import pytest

from mmteleop.console.app.viser_app import ConsoleApp, check_bind
from mmteleop.errors import ConfigError
from mmteleop.server.live.process import free_port


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "::1", "127.0.0.2"])
def test_loopback_binds_quietly(host: str, capsys: pytest.CaptureFixture[str]) -> None:
    check_bind(host, allow_remote=False)
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.5", "console.example"])
def test_beyond_loopback_is_refused_without_the_flag(host: str) -> None:
    with pytest.raises(ConfigError, match="--allow-remote"):
        check_bind(host, allow_remote=False)
    with pytest.raises(ConfigError, match="its key would travel in clear"):
        ConsoleApp("http://127.0.0.1:8000", "c1", "tok", host=host)


def test_the_flag_binds_with_a_warning(capsys: pytest.CaptureFixture[str]) -> None:
    check_bind("0.0.0.0", allow_remote=True)
    assert "WARNING: console bound to 0.0.0.0" in capsys.readouterr().err


def test_up_keeps_the_consoles_on_loopback(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """`up --host 0.0.0.0` binds the server there; the consoles stay on 127.0.0.1."""
    import mmteleop.cli.launch as launch

    seen: dict[str, object] = {}

    class Stop(Exception):
        pass

    def fake_popen(cmd: list[str], env: dict[str, str], **_: object) -> object:
        seen["server_host"] = cmd[cmd.index("--host") + 1]
        raise Stop

    monkeypatch.setattr(launch.subprocess, "Popen", fake_popen)
    real_check = launch.check_bind

    def spy(host: str, allow: bool) -> None:
        seen["console_host"] = host
        real_check(host, allow)

    monkeypatch.setattr(launch, "check_bind", spy)
    with pytest.raises(Stop):
        launch.run_up("default", host="0.0.0.0", port=free_port(), low_poly=True,
                      log=tmp_path / "up.sqlite")  # fmt: skip
    assert seen == {"server_host": "0.0.0.0", "console_host": "127.0.0.1"}
