"""Bad input gets a clear 4xx naming what is wrong, never a 500 (issue 12, items 2, 3, 8)."""

from __future__ import annotations

from typing import Any

import pytest

from tests.server.live.conftest import Live, auth


@pytest.mark.parametrize(
    ("body", "field", "needle"),
    [
        ({"object_ids": ["g1", "g1"]}, "body.object_ids", "lists 'g1' twice"),
        ({"object_ids": ["x" * 65]}, "body.object_ids.0", "at most 64 characters"),
        ({"object_ids": ["g1"], "extra": 1}, "body.extra", "Extra inputs"),
    ],
)
async def test_a_bad_request_body_is_422_naming_the_field(
    live: Live, body: dict[str, Any], field: str, needle: str
) -> None:
    live.advance(0.5)
    r = await live.http.post("/consoles/c1/request", json=body, headers=auth("c1"))
    assert r.status_code == 422, r.text
    assert r.json()["field"] == field and needle in r.json()["detail"]
    assert live.state.log.count("dir = 'in'") == 0
