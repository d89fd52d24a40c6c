"""Every message of the socket API, one definition: each request and each line the daemon sends, its fields,
their JSON types and whether they are always there.

From it `host/socket_api.schema.json` (JSON Schema 2020-12, shipped for apps in any language) is generated:
`python -m shapesense.host.messages --write`; a test fails when the file is stale, another when a table in
SOCKET_API.md names other fields, and the tests validate every line the daemon sends them against it, so a
field cannot go undocumented. The meaning of each field is SOCKET_API.md's.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from shapesense.host.socket_json import ERROR_CODES

SCHEMA_PATH = Path(__file__).with_name("socket_api.schema.json")
SCHEMA_ID = "https://shapesense.invalid/socket_api.schema.json"

STRING, INT, NUMBER, BOOL = {"type": "string"}, {"type": "integer"}, {"type": "number"}, {"type": "boolean"}
HEALTH = {"enum": ["ok", "open", "intermittent", "saturated", "stuck", "noisy", "drifting"]}
STATUS = {"enum": ["ok", "stuck_low", "timeout", "saturated", "frozen", "stale", "invalid"]}
SHAPE_FIELDS = (
    "seq", "mcu_time_us", "host_time", "points", "strain_raw", "strain", "patch_id", "model_id", "status", "flags",
    "health", "degraded", "inputs_used", "in_range",
)  # fmt: skip  # a SHAPE's fields in the order a line has them (WATCH and POLL `fields` choose from these)
SHAPE_FIELD = {"enum": list(SHAPE_FIELDS)}


def nullable(schema: dict) -> dict:
    """The schema, or null."""
    return {"anyOf": [schema, {"type": "null"}]}


def array(items: dict, length: int | None = None) -> dict:
    """A list of items, of exactly `length` when given."""
    schema = {"type": "array", "items": items}
    return schema | ({"minItems": length, "maxItems": length} if length is not None else {})


def obj(properties: dict, required: tuple[str, ...] = ()) -> dict:
    """A nested object with these properties (no others)."""
    return {"type": "object", "properties": properties, "required": list(required), "additionalProperties": False}


SIX_HEALTH = array(HEALTH, 6)
MASKS = ("fresh", "timeout", "saturated", "frozen")
PATCH = {"patch_id": STRING, "firmware": STRING, "protocol": INT, "build_id": STRING, "rate_hz": NUMBER}
MODEL = {"model_id": STRING, "path": STRING, "kind": nullable(STRING), "fallback": BOOL, "degraded_inference": BOOL}
POINT = array(NUMBER, 3)
REQUEST_ID = {"anyOf": [{"type": "string", "maxLength": 64}, {"type": "integer"}]}

# one patch's part of INFO and STATS (the first patch's at the top level, every patch's in `patches`)
PATCH_INFO = {
    "connected": (BOOL, True),
    "patch": (nullable(obj(PATCH, tuple(PATCH))), True),
    "model": (nullable(obj(MODEL, tuple(MODEL))), True),
    "tare_counts": (nullable(array(NUMBER, 6)), True),
    "tare_source": ({"enum": ["stored", "model card", None]}, True),
    "registry": (nullable(STRING), True),
    "health": (SIX_HEALTH, True),
    "error": (nullable(STRING), True),
}
PATCH_STATS = {
    **{k: (INT, True) for k in ("frames", "shapes", "line_drops", "drops", "crc_errors", "bad_frames", "resyncs")},
    "recovered": (INT, True),
    **{k: (INT, True) for k in ("connects", "disconnects")},
    "inference_ms": (obj({"p50": NUMBER, "p99": NUMBER}, ("p50", "p99")), True),
}


def per_patch(fields: dict[str, tuple[dict, bool]]) -> dict:
    """One entry of INFO's or STATS's `patches`: its serial port and the patch's fields, all there."""
    return obj({"port": nullable(STRING), **{k: schema for k, (schema, _) in fields.items()}}, ("port", *fields))


# name -> (schema, always there)
REQUESTS: dict[str, dict[str, tuple[dict, bool]]] = {
    "WATCH": {
        "enable": (BOOL, False),
        "rate": ({"type": "number", "exclusiveMinimum": 0, "maximum": 1000}, False),
        "fields": (array(SHAPE_FIELD) | {"minItems": 1}, False),
        "patches": (array(STRING) | {"maxItems": 64}, False),
    },
    "POLL": {"fields": (array(SHAPE_FIELD) | {"minItems": 1}, False), "patch": (STRING, False)},
    "VERSION": {},
    "INFO": {},
    "TARE": {"clear": ({"const": True}, False), "patch": (STRING, False)},
    "PATCH_ID": {"set": (STRING, True), "patch": (STRING, False)},
    "STATS": {},
    "CLOCK": {"patch": (STRING, False)},
    "PORT": {"add": (STRING, False), "remove": (STRING, False)},
}

SHAPE = {
    "seq": (INT, True),
    "mcu_time_us": (INT, True),
    "host_time": (NUMBER, True),
    "points": (nullable(array(POINT, 20)), True),
    "strain_raw": (array(INT, 6), True),
    "strain": (nullable(array(NUMBER, 6)), True),
    "patch_id": (STRING, True),
    "model_id": (STRING, True),
    "status": (STATUS, True),
    "drops": ({"type": "integer", "minimum": 1}, False),
    "flags": (obj({k: INT for k in MASKS}, MASKS), True),
    "health": (SIX_HEALTH, True),
    "degraded": (BOOL, True),
    "inputs_used": (array(INT), True),
    "in_range": (nullable(BOOL), True),
}  # fmt: skip

# every line the daemon sends, by class: replies and events
SENT: dict[str, dict[str, tuple[dict, bool]]] = {
    "VERSION": {
        "release": (STRING, True),
        "api": (STRING, True),
        "protocol": (INT, True),
        "capabilities": (array(STRING), True),
    },
    "SHAPE": SHAPE,
    "DEVICE": {
        "event": ({"enum": ["state", "connected", "disconnected", "error", "health", "removed"]}, True),
        "port": (nullable(STRING), False),
        "connected": (BOOL, False),
        "error": (nullable(STRING), False),
        "patch_id": (nullable(STRING), False),
        "firmware": (STRING, False),
        "protocol": (INT, False),
        "rate_hz": (NUMBER, False),
        "reset_cause": (INT, False),
        "connection": (INT, False),
        "message": (STRING, False),
        "health": (SIX_HEALTH, False),
        "changed": ({"type": "object", "additionalProperties": HEALTH}, False),
    },
    "MODEL": {
        "event": ({"enum": ["loaded", "fallback", "error"]}, True),
        "model_id": (nullable(STRING), True),
        "message": (STRING, True),
        "port": (nullable(STRING), False),
        "patch_id": (STRING, False),
    },
    "INFO": {
        **PATCH_INFO,
        "patches": (array(per_patch(PATCH_INFO)), True),
    },
    "STATS": {
        **PATCH_STATS,
        **{k: (INT, True) for k in ("clients", "client_drops", "client_request_waits")},
        "client_event_drops": (INT, True),
        "uptime_s": (NUMBER, True),
        "patches": (array(per_patch(PATCH_STATS)), True),
    },
    "CLOCK": {
        "connection": (INT, True),
        "mcu_ref_us": (INT, True),
        "host_ref_s": (NUMBER, True),
        "rate": (NUMBER, True),
        "uncertainty_s": (NUMBER, True),
        "round_trips": (INT, True),
        "clock": ({"const": "monotonic"}, True),
        "wall_minus_monotonic_s": (NUMBER, True),
    },
    "TARE": {
        "status": ({"enum": ["started", "done", "cleared"]}, True),
        "frames": (INT, False),
        "patch_id": (STRING, False),
        "tare_counts": (nullable(array(NUMBER, 6)), False),
    },
    "PATCH_ID": {
        "status": ({"enum": ["sent", "stored"]}, True),
        "patch_id": (STRING, True),
        "registry": (nullable(STRING), False),
    },
    "POLL": {"shape": (nullable({"$ref": "#/$defs/poll_shape"}), True)},
    "PORT": {
        "status": ({"enum": ["added", "removed", "served"]}, True),
        "port": (STRING, True),
        "ports": (array(nullable(STRING)), True),
    },
    "WATCH": {
        "enable": (BOOL, True),
        "rate": (nullable(NUMBER), True),
        "fields": (nullable(array(SHAPE_FIELD)), True),
        "patches": (nullable(array(STRING)), True),
    },
    "ERROR": {"code": ({"enum": list(ERROR_CODES)}, True), "message": (STRING, True)},
}  # fmt: skip


def _message(name: str, fields: dict[str, tuple[dict, bool]], every_field_required: bool = True) -> dict:
    """One message's schema: its class, its fields (no others), a request `id` on any of them."""
    properties = {"class": {"const": name}, **{k: schema for k, (schema, _) in fields.items()}, "id": REQUEST_ID}
    required = ["class"] + [k for k, (_, always) in fields.items() if always and every_field_required]
    return {"type": "object", "properties": properties, "required": required, "additionalProperties": False}


def schema() -> dict:
    """The JSON Schema of the socket API: `$defs.request` (client → daemon), `$defs.message` (daemon → client);
    a SHAPE is whole, or compact (WATCH or POLL `fields`: any of its fields)."""
    sent = [_message(name, fields) for name, fields in SENT.items()]
    sent[list(SENT).index("SHAPE")] = {"anyOf": [_message("SHAPE", SHAPE), {"$ref": "#/$defs/compact_shape"}]}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": SCHEMA_ID,
        "title": "ShapeSense socket API (host/SOCKET_API.md): one JSON object per line",
        "$defs": {
            "request": {"oneOf": [_message(name, fields) for name, fields in REQUESTS.items()]},
            "message": {"oneOf": sent},
            "compact_shape": _message("SHAPE", SHAPE, every_field_required=False),
            "poll_shape": _message("SHAPE", {k: v for k, v in SHAPE.items() if k != "drops"}, False),
        },
        "anyOf": [{"$ref": "#/$defs/request"}, {"$ref": "#/$defs/message"}],
    }


def schema_text() -> str:
    """The schema file's text."""
    return json.dumps(schema(), indent=1, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Prints the schema, or writes host/socket_api.schema.json with --write."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--write", action="store_true", help=f"write {SCHEMA_PATH.name}")
    args = parser.parse_args(argv)
    if args.write:
        SCHEMA_PATH.write_text(schema_text())
    else:
        sys.stdout.write(schema_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
