"""Schemathesis over the OpenAPI document against a real uvicorn server on 127.0.0.1.

Every operation gets generated requests (valid and invalid), sent with an operator
token: no answer may be a 5xx, every answer's status must be documented for its
operation, and every body must match the documented schema (the refusals' too:
:class:`mmteleop.server.live.responses.ErrorBody`). Bounded to about a minute.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import schemathesis
import uvicorn
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import CHECKS

from mmteleop.server.live.app import create_app
from tests.server.live.conftest import TOKENS, settings_for

pytestmark = pytest.mark.slow

CHECKED = ["not_a_server_error", "status_code_conformance", "content_type_conformance",
           "response_schema_conformance"]  # fmt: skip
# Not "positive_data_acceptance": a schema-valid command sequence may still be refused
# (422) by rules JSON Schema cannot state: t_e strictly increasing, one joint count,
# t'_E after t_E, the arm's joint limits, t_e in the future.
EXAMPLES = 100  # per operation (about 20 operations): about a minute in all


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def server_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A real uvicorn server (wall clock, its driver running) in a thread."""
    tmp = tmp_path_factory.mktemp("fuzz")
    port = _free_port()
    cfg = settings_for(Path(tmp), port=port, rest_rate_per_s=5000.0, rest_burst=5000,
                       ingress_bytes_per_s=1e9, ingress_bytes_burst=1 << 30,
                       auth_fail_burst=100000)  # fmt: skip
    app = create_app(cfg)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error",
                                           lifespan="on"))  # fmt: skip
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    end = time.monotonic() + 60
    while time.monotonic() < end:
        try:
            if httpx.get(url + "/health", timeout=1).status_code == 200:
                break
        except httpx.HTTPError:
            time.sleep(0.1)
    yield url
    server.should_exit = True
    thread.join(15)
    assert app.state.live.engine.failure is None, app.state.live.engine.failure


def test_every_operation_answers_as_documented(server_url: str) -> None:
    api = schemathesis.openapi.from_url(server_url + "/openapi.json")
    checks = [c for c in CHECKS.get_all() if c.__name__ in CHECKED]
    headers = {"Authorization": f"Bearer {TOKENS['c1']}"}
    operations = [r.ok() for r in api.get_all_operations()]
    assert len(operations) >= 18
    calls = 0
    for op in operations:

        @given(case=op.as_strategy())
        @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                  suppress_health_check=list(HealthCheck))  # fmt: skip
        def run(case: schemathesis.Case) -> None:
            nonlocal calls
            calls += 1
            case.call_and_validate(headers=headers, checks=checks)

        run()
    assert calls >= 10 * len(operations)
