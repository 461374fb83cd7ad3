"""The documented error answers of the REST API (one body shape for every refusal).

Every refusal, wherever it is decided (the gate, a dependency, a route, the guard,
validation), answers an :class:`ErrorBody`: ``code`` (machine-readable), ``detail``
(what is wrong, for a person), ``field`` (the offending field, if one) and, for
validation errors, ``errors`` (each with its location). The routers declare these
statuses so the OpenAPI document lists every status an operation can answer.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field


class FieldError(BaseModel):
    """One validation error."""

    loc: list[str] = Field(description="Where: 'body', then the field path.")
    msg: str
    type: str


class ErrorBody(BaseModel):
    """Why a request was refused."""

    code: str = Field(description="Machine-readable reason, e.g. 'malformed', 'no_permission'.")
    detail: str = Field(description="What is wrong, naming the field or rule.")
    field: str | None = Field(default=None, description="Offending field path, if one.")
    errors: list[FieldError] | None = Field(default=None, description="Validation errors.")


def _err(what: str) -> dict[str, Any]:
    return {"model": ErrorBody, "description": what}


AUTHENTICATED: dict[int | str, dict[str, Any]] = {
    401: _err("No token, unknown token or not a Bearer token."),
    403: _err("Origin not allowed, or the token may not do this."),
    413: _err("Request body over the limit."),
    422: _err("Malformed input (the field is named)."),
    429: _err("Over the token's rate or byte limit, or too many failed authentications."),
    503: _err("The server's scheduler failed; every arm holds."),
}
"""Statuses every authenticated operation may answer."""

COMMANDING: dict[int | str, dict[str, Any]] = {
    404: _err("Unknown party or object."),
    409: _err("Not in a group, e-stop latched, or the session has ended."),
}
"""Statuses of the operations that act (requests, releases, commands, safety)."""

PUBLIC: dict[int | str, dict[str, Any]] = {
    403: _err("Origin not allowed."),
    429: _err("Over the per-address rate limit."),
}
"""Statuses of the public operations (``/health``)."""
