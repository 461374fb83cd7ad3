"""The project installs from its wheel and runs from there, apart from the checkout.

The test copies the checkout's files (tracked and new ones, no venv, no build
output) to a scratch folder, builds the wheel there (``pip wheel --no-deps``),
installs it into a fresh venv (no system site-packages, no pip of its own), and
starts ``mmteleop server`` and ``mmteleop console`` from that venv with the scratch
folder as working directory. The dependencies are the project venv's (a ``.pth``
path line: its own ``.pth`` hooks are replayed except the editable install's, so
the checkout is not importable); the test checks that ``mmteleop``, ``mmteleop.server`` and
``mmteleop.console`` are imported from the fresh venv, and that no top-level ``console``,
``server``, ``scenarios`` or ``robot_model`` is installed. Then ``/`` and its script answer 200
on the server (package data: ``server/live/static``) and on the console.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import sysconfig
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from mmteleop.server.live.process import free_port

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def _checkout_files() -> list[str]:
    out = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT, check=True, capture_output=True,
    ).stdout.decode()  # fmt: skip
    return [f for f in out.split("\0") if f and (ROOT / f).is_file()]


def _deps_pth(venv_site: Path) -> None:
    """Let the fresh venv import the project venv's dependencies, not the checkout."""
    deps = Path(sysconfig.get_paths()["purelib"])
    lines = [str(deps)]
    for pth in sorted(deps.glob("*.pth")):
        if pth.name.startswith("__editable__") or "mmteleop" in pth.name:
            continue  # the checkout's editable install: left out on purpose
        lines += [ln for ln in pth.read_text().splitlines() if ln.startswith("import ")]
    (venv_site / "zz_project_deps.pth").write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The fresh venv's ``bin`` folder, with the wheel installed."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    for rel in _checkout_files():
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, src / rel)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "-w", str(tmp / "dist"), str(src)],
                   check=True, cwd=tmp)  # fmt: skip
    (wheel,) = (tmp / "dist").glob("mmteleop-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    subprocess.run([*pip, "--python", str(py), "install", "--no-deps", str(wheel)], check=True)
    site = Path(subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True, capture_output=True, text=True).stdout.strip())  # fmt: skip
    _deps_pth(site)
    shutil.rmtree(src)  # nothing of the checkout is left beside the install
    yield venv / "bin"


def test_packages_come_from_the_wheel(installed: Path) -> None:
    code = (
        "import json, mmteleop, mmteleop.server.live.routes.overview as o,"
        " mmteleop.console.agent.agent as con, mmteleop.scenarios.schema.config as c;"
        "print(json.dumps([mmteleop.__file__, con.__file__, str(o.STATIC),"
        " sorted(c.builtin_scenarios())]))"
    )
    mm, con, static, shipped = json.loads(subprocess.run(
        [str(installed / "python"), "-c", code], check=True, capture_output=True, text=True,
        cwd=installed.parent.parent).stdout)  # fmt: skip
    venv = str(installed.parent)
    assert mm.startswith(venv) and con.startswith(venv) and static.startswith(venv)
    site = Path(mm).parent.parent
    # One namespace: nothing generic lands beside mmteleop in site-packages.
    for name in ("console", "server", "scenarios", "robot_model"):
        assert not (site / name).exists(), name
        assert (site / "mmteleop" / name / "__init__.py").is_file(), name
    assert not mm.startswith(str(ROOT))
    assert "default" in shipped and "paper/group4" in shipped


def _wait_line(proc: subprocess.Popen[str], pattern: str, timeout_s: float) -> re.Match[str]:
    end = time.monotonic() + timeout_s
    assert proc.stdout is not None
    seen = []
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            if proc.poll() is not None:
                break
            continue
        seen.append(line)
        if m := re.search(pattern, line):
            return m
    raise AssertionError(f"no line matching {pattern!r}: {''.join(seen)[-2000:]}")


def test_server_and_console_run_from_the_wheel(installed: Path) -> None:
    work = installed.parent.parent
    port = free_port()
    log = work / "session.sqlite"
    mm = str(installed / "mmteleop")
    server = subprocess.Popen([mm, "server", "default", "--host", "127.0.0.1", "--port",
                               str(port), "--log", str(log)], cwd=work,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
    console: subprocess.Popen[str] | None = None
    url = f"http://127.0.0.1:{port}"
    try:
        end = time.monotonic() + 240  # a loaded 2-core host: imports take long
        while True:
            assert server.poll() is None, server.stderr.read() if server.stderr else ""
            assert time.monotonic() < end, "the installed server did not answer /health"
            try:
                if httpx.get(url + "/health", timeout=2.0).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.3)
        page = httpx.get(url + "/", timeout=5.0)
        assert page.status_code == 200, page.text
        assert "overview.js" in page.text
        script = httpx.get(url + "/static/overview.js", timeout=5.0)
        assert script.status_code == 200 and "javascript" in script.headers["content-type"]

        tokens = work / "session.sqlite.tokens.json"
        console = subprocess.Popen(
            [
                mm,
                "console",
                "--operator",
                "c1",
                "--server",
                url,
                "--token-file",
                str(tokens),
                "--port",
                str(free_port()),
                "--low-poly",
            ],
            cwd=work,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        m = _wait_line(console, r"console c1: (http://\S+)", 180)
        # The printed URL carries the page's key; the console answers with its cookie.
        with httpx.Client(follow_redirects=True, timeout=10.0) as browser:
            cpage = browser.get(m.group(1))
        assert cpage.status_code == 200, cpage.text[:300]
        curl = str(cpage.url).split("?")[0].rstrip("/")
        # viser's page carries its script inline (compressed); a referenced one is fetched.
        srcs = re.findall(r'<script[^>]*src="([^"]+)"', cpage.text)
        if srcs:
            src = srcs[0] if srcs[0].startswith("http") else f"{curl}/{srcs[0].lstrip('./')}"
            cscript = httpx.get(src, timeout=10.0)
            assert cscript.status_code == 200 and len(cscript.content) > 1000
        else:
            scripts = re.findall(r"<script[^>]*>", cpage.text)
            assert scripts and max(map(len, scripts)) > 10_000, "no console script on the page"
    finally:
        for p in (console, server):
            if p is not None and p.poll() is None:
                p.terminate()
                try:
                    p.wait(15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)
            for pipe in (p.stdout, p.stderr) if p is not None else ():
                if pipe is not None:
                    pipe.close()
