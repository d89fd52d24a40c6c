"""The tares the daemon keeps across restarts: one JSON file per patch id in its state folder.

A TARE (host/SOCKET_API.md) measures the patch's rest reading; the daemon keeps it under the patch's id and
applies it instead of the model card's `tare_counts` until it is cleared. The files are written atomically
and are not world-readable; an id that is not a safe file name, or a daemon without a state folder, keeps
no tare.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
from shapesense.host.registry import safe_patch_id


class TareStore:
    """Stored tares by patch id ('' for a patch without one), in `folder` (None: nothing is kept)."""

    def __init__(self, folder: Path | None):
        self.folder = folder

    def path(self, patch_id: str) -> Path | None:
        """The file that holds this patch's tare, or None when none can be kept."""
        if self.folder is None or (patch_id and not safe_patch_id(patch_id)):
            return None
        return self.folder / f"tare-{patch_id or 'unnamed'}.json"

    def save(self, patch_id: str, tare: np.ndarray) -> None:
        """Keeps the patch's tare (6 counts), replacing the file atomically."""
        path = self.path(patch_id)
        if path is None:
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o640)  # not world-readable
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps({"patch_id": patch_id, "tare_counts": np.asarray(tare).tolist(), "time": time.time()}))
        os.chmod(tmp, 0o640)
        tmp.replace(path)

    def load(self, patch_id: str) -> np.ndarray | None:
        """The patch's stored tare (6,), or None (none kept, or a file that does not hold six counts)."""
        path = self.path(patch_id)
        try:
            values = np.asarray(json.loads(path.read_text())["tare_counts"], np.float64) if path else None
        except (OSError, ValueError, KeyError):
            return None
        return values if values is not None and values.shape == (6,) else None

    def clear(self, patch_id: str) -> None:
        """Forgets the patch's stored tare."""
        path = self.path(patch_id)
        if path is not None:
            path.unlink(missing_ok=True)
