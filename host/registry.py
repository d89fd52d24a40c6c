"""The model registry: one directory per patch id with its adapted model, plus the base model as fallback.

Layout (written by the calibration tool, atomically: files are replaced by rename):

    REGISTRY/<patch_id>/model.onnx   the patch's model (card embedded; card.json next to it)
    BASE                             the base model (a model directory or .onnx file)

`ModelRegistry.select(patch_id)` chooses the connected patch's model (its own, else the base) and
`.model` is the one serving; `poll()` notices a replaced or new file and reloads it; a broken file is
reported and the previous model keeps serving.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from shapesense.host.inference import LoadedModel, ModelError, file_stamp, load_model
from shapesense.host.protocol import valid_patch_id

log = logging.getLogger("shapesense.registry")

SHIPPED_BASE_MODEL = Path(__file__).resolve().parents[1] / "models" / "base"  # the package's base model (the default)


def safe_patch_id(patch_id: str) -> bool:
    """Whether a patch id from the device may name a file: the firmware's rule (protocol.valid_patch_id)."""
    return patch_id.isascii() and valid_patch_id(patch_id.encode("ascii"))


@dataclass
class ModelEvent:
    """What changed: kind is 'loaded', 'fallback' or 'error'."""

    kind: str
    model_id: str | None
    message: str


class ModelRegistry:
    """Chooses, loads and reloads the model of the connected patch."""

    def __init__(self, registry_dir: Path | None, base: Path):
        self.registry_dir = Path(registry_dir) if registry_dir else None
        self.base_path = Path(base)
        self.patch_id: str | None = None  # None until a patch has said HELLO
        self.model: LoadedModel | None = None
        self._failed_stamp: tuple[Path, tuple[int, int]] | None = None

    def patch_model_path(self, patch_id: str) -> Path | None:
        """Where a patch's own model lives (None for an unset or unsafe id)."""
        if not self.registry_dir or not safe_patch_id(patch_id or ""):
            return None
        return self.registry_dir / patch_id / "model.onnx"

    def wanted_path(self) -> tuple[Path, bool]:
        """(the model file to serve, whether it is the patch's own)."""
        own = self.patch_model_path(self.patch_id or "")
        if own is not None and own.exists():
            return own, True
        base = self.base_path / "model.onnx" if self.base_path.is_dir() else self.base_path
        return base, False

    def select(self, patch_id: str) -> list[ModelEvent]:
        """Switches to a (newly connected) patch; returns what happened."""
        self.patch_id = patch_id
        return self.poll(force=True)

    def poll(self, force: bool = False) -> list[ModelEvent]:
        """Reloads when the wanted file is new or replaced; cheap when nothing changed."""
        path, own = self.wanted_path()
        try:
            stamp = file_stamp(path)
        except OSError:
            if self.model is None:
                return [ModelEvent("error", None, f"no model at {path}")]
            return []
        if not force and self.model is not None and self.model.path == path and self.model.stamp == stamp:
            return []
        if self._failed_stamp == (path, stamp):
            return []  # already reported; wait for the file to change
        try:
            model = load_model(path)
        except ModelError as exc:
            self._failed_stamp = (path, stamp)
            keep = f"; still serving {self.model.model_id}" if self.model else ""
            log.error("model load failed: %s%s", exc, keep)
            return [ModelEvent("error", self.model.model_id if self.model else None, f"{exc}{keep}")]
        self._failed_stamp = None
        self.model = model
        if own:
            return [ModelEvent("loaded", model.model_id, f"model {model.model_id} for patch {self.patch_id!r}")]
        if self.patch_id is None:
            reason = "no patch connected yet"
        elif self.patch_id:
            reason = f"no model for patch {self.patch_id!r} in the registry"
        else:
            reason = "the patch has no id"
        log.warning("%s: using the base model %s", reason, model.model_id)
        return [ModelEvent("fallback", model.model_id, f"{reason}; using the base model {model.model_id}")]
