"""Setting a patch's id through the running daemon: the socket's PATCH_ID request → the firmware's SET_PATCH_ID.

The daemon owns the serial port, so a commissioning tool (or a technician) names a new patch through it:
the request is checked as the host checks ids (host/protocol.py `set_patch_id_command`), the command goes out on
the link, and when the patch acknowledges it the daemon serves the patch under its new id (its stored tare,
its model from the registry) and tells the client. One request at a time is pending per id.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

from shapesense.host import protocol as p
from shapesense.host import protocol_constants as pc


@dataclass
class PatchIdRequests:
    """The PATCH_ID requests sent to the patch and not yet acknowledged: (asker, patch id) in order; the
    asker is whatever the daemon needs to answer it (its client and the request's id)."""

    pending: list[tuple[object, str]] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def send(self, client: object, patch_id: object, send_frame) -> dict:
        """Checks the id, sends SET_PATCH_ID through send_frame(bytes); the reply (ValueError for a bad id)."""
        if not isinstance(patch_id, str):
            raise ValueError("PATCH_ID needs `set`: the new id, a string")
        command = p.set_patch_id_command(patch_id)  # ValueError for an id the host would not accept
        with self._lock:
            self.pending.append((client, patch_id))
        send_frame(p.encode_frame(command))
        return {"class": "PATCH_ID", "status": "sent", "patch_id": patch_id}

    def answered(self, message: object) -> tuple[list[object], str, str | None] | None:
        """For the patch's ACK or ERROR of SET_PATCH_ID: (clients, patch id, error or None); None for others."""
        if not isinstance(message, p.Ack | p.ErrorReply) or message.command != pc.CMD_SET_PATCH_ID:
            return None
        with self._lock:
            if not self.pending:
                return None
            client, patch_id = self.pending.pop(0)
        if isinstance(message, p.ErrorReply):
            return [client], patch_id, f"the patch refused the id (error code {message.code})"
        return [client], patch_id, None
