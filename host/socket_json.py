"""Strict JSON lines both ways (host/SOCKET_API.md, "Transport"): what a client may send, what the daemon sends."""

from __future__ import annotations

import json
import logging

from shapesense.host.errors import ShapeSenseError

log = logging.getLogger("shapesense.socket")
MAX_INT_DIGITS = 18


class RequestError(ShapeSenseError, ValueError):
    """A request line that is not acceptable JSON."""


def _reject_constant(name: str) -> None:
    raise RequestError(f"{name} is not JSON")


def _finite_float(text: str) -> float:
    value = float(text)
    if value in (float("inf"), float("-inf")):
        raise RequestError(f"number {text[:20]} is out of range")
    return value


def _bounded_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise RequestError(f"integer of {len(text)} digits is out of range")
    return int(text)


def parse_request(line: bytes) -> object:
    """Strict JSON: no NaN/Infinity, finite floats, integers of at most 18 digits, bounded nesting."""
    try:
        return json.loads(line, parse_constant=_reject_constant, parse_float=_finite_float, parse_int=_bounded_int)
    except RecursionError:
        raise RequestError("nested too deeply") from None


def encode(obj: dict) -> bytes:
    """One protocol line (strict JSON: a non-finite number is a bug, reported as an ERROR line)."""
    try:
        return (json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n").encode()
    except ValueError as exc:
        log.error("refused to send invalid JSON for %s: %s", obj.get("class"), exc)
        return encode(error("failed", f"internal error: {obj.get('class')} reply was not valid JSON"))


ERROR_CODES = {  # ERROR `code`: one stable name per kind of refusal (SOCKET_API.md, "ERROR", lists them)
    "malformed": "the line is not strict JSON, not an object, has no `class`, or a bad `id`",
    "too_long": "the line is longer than 64 KiB (discarded)",
    "unknown_class": "no request of that `class`",
    "bad_arguments": "the request's fields are not what it takes (the message says what it takes)",
    "not_allowed": "a state-changing request from a client without the rights",
    "no_patch": "the request needs a connected patch and none is",
    "which_patch": "several patches are served: the request must name one (`patch`: its id or port)",
    "no_such_patch": "the request's `patch` names no patch this daemon serves",
    "patch_refused": "the patch refused the command (PATCH_ID)",
    "not_ready": "the daemon cannot answer yet (CLOCK right after a connect): ask again in a second",
    "too_many_clients": "the daemon serves its limit of clients: this connection is closed",
    "idle": "neither watching nor asking for too long: this connection is closed",
    "failed": "the request failed inside the daemon (logged; a bug)",
}


def error(code: str, message: str) -> dict:
    """An ERROR object: `code` one of ERROR_CODES, `message` for people."""
    if code not in ERROR_CODES:
        raise ValueError(f"no ERROR code {code!r}")
    return {"class": "ERROR", "code": code, "message": message}
