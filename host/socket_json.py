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
        return encode(error(f"internal error: {obj.get('class')} reply was not valid JSON"))


def error(message: str) -> dict:
    """An ERROR object."""
    return {"class": "ERROR", "message": message}
