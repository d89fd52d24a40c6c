"""The one dataset format for real and simulated data (models/DATASET.md). numpy only: no torch here."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from shapesense.host.errors import ShapeSenseError

FORMAT = "shapesense-dataset"
VERSION = 1
POINTS = 20


class DatasetError(ShapeSenseError, ValueError):
    """A file that is not a valid ShapeSense dataset, with the reason."""


@dataclass
class Dataset:
    """N samples: raw strain counts (N, 6), feature points in mm relative to point 11 (N, 20, 3)."""

    strain_counts: np.ndarray  # (N, 6) int32, raw HX711 counts as the device sent them
    points_mm: np.ndarray  # (N, 20, 3) float32
    timestamps_s: np.ndarray  # (N,) float64, host time of each strain frame
    array_id: str
    family: np.ndarray | None = None  # (N,) int8 index into metadata["families"], -1 unknown
    level: np.ndarray | None = None  # (N,) int8 bending level 1..5, 0 flat, -1 unknown
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.strain_counts)
        self.strain_counts = np.asarray(self.strain_counts, dtype=np.int32)
        self.points_mm = np.asarray(self.points_mm, dtype=np.float32)
        self.timestamps_s = np.asarray(self.timestamps_s, dtype=np.float64)
        self.family = np.full(n, -1, np.int8) if self.family is None else np.asarray(self.family, np.int8)
        self.level = np.full(n, -1, np.int8) if self.level is None else np.asarray(self.level, np.int8)
        if self.strain_counts.shape != (n, 6) or self.points_mm.shape != (n, POINTS, 3):
            raise DatasetError(f"bad shapes: strain {self.strain_counts.shape}, points {self.points_mm.shape}")
        if not (len(self.timestamps_s) == len(self.family) == len(self.level) == n):
            raise DatasetError("timestamps, family and level must have one entry per sample")

    def __len__(self) -> int:
        return len(self.strain_counts)

    def subset(self, index: np.ndarray) -> Dataset:
        """The samples at `index` (indices or a boolean mask), same metadata."""
        return Dataset(
            self.strain_counts[index],
            self.points_mm[index],
            self.timestamps_s[index],
            self.array_id,
            self.family[index],
            self.level[index],
            dict(self.metadata),
        )

    def content_hash(self) -> str:
        """SHA-256 of the samples (not the metadata): identifies the training data in model cards."""
        h = hashlib.sha256()
        for a in (self.strain_counts, self.points_mm, self.timestamps_s):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()

    def save(self, path: Path) -> None:
        """Writes the dataset as .npz, atomically (a temporary file renamed into place)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez_compressed(
                f,
                format=np.array(FORMAT),
                version=np.array(VERSION),
                strain_counts=self.strain_counts,
                points_mm=self.points_mm,
                timestamps_s=self.timestamps_s,
                array_id=np.array(self.array_id),
                family=self.family,
                level=self.level,
                metadata_json=np.array(json.dumps(self.metadata)),
            )
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> Dataset:
        """Reads a dataset; raises DatasetError with the reason when the file is not one."""
        try:
            with np.load(Path(path), allow_pickle=False) as z:
                if str(z["format"]) != FORMAT:
                    raise DatasetError(f"{path}: not a ShapeSense dataset (format {z['format']})")
                if int(z["version"]) > VERSION:
                    raise DatasetError(f"{path}: dataset version {int(z['version'])} is newer than {VERSION}")
                return cls(
                    z["strain_counts"],
                    z["points_mm"],
                    z["timestamps_s"],
                    str(z["array_id"]),
                    z["family"],
                    z["level"],
                    json.loads(str(z["metadata_json"])),
                )
        except DatasetError:
            raise
        except (OSError, KeyError, ValueError, EOFError) as exc:
            raise DatasetError(f"{path}: cannot read dataset: {exc}") from exc
