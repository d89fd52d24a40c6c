"""Distinct samples and near-copies: which of a session's samples count towards its target.

A sample whose strain lies within DISTINCT_COUNTS (6-gauge distance, excluded gauges ignored) of a distinct
sample already taken is a near-copy of it. Up to MAX_COPIES near-copies of each distinct sample are kept
for the fit (each is a fresh reading of that shape: together they average the gauges' noise, and a session
weighted as it was bent fits the range better than one thinned to its distinct shapes, DECISIONS.md); they
never count towards `--samples` or the coverage cells. Further copies are rejected as `duplicate`: a held
shape would otherwise outweigh the rest of the session.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

DISTINCT_COUNTS = 1.5e5  # this near (6-gauge distance) a taken sample is a copy: ~0.03 mm of shape on the twin
MAX_COPIES = 3  # near-copies kept per distinct sample (a held shape weighs at most 1 + MAX_COPIES samples)


class NearCopies:
    """The distinct samples taken so far and how many near-copies each has kept."""

    def __init__(self, excluded: Iterable[int] = (), max_copies: int = MAX_COPIES):
        self.excluded = tuple(sorted(set(excluded)))
        self.max_copies = max_copies
        self._used = [c for c in range(6) if c not in self.excluded]
        self._distinct = np.empty((64, len(self._used)))  # (capacity, used gauges); the first `count` rows taken
        self._copies: list[int] = []  # per distinct sample: near-copies kept

    @property
    def count(self) -> int:
        """Distinct samples taken."""
        return len(self._copies)

    def judge(self, counts: np.ndarray) -> tuple[str, int]:
        """('distinct', -1), ('copy', i) or ('duplicate', i) for counts (6,): i is the nearest distinct sample."""
        if not self._copies:
            return "distinct", -1
        x = np.asarray(counts, np.float64)[self._used]
        distance = np.linalg.norm(self._distinct[: self.count] - x, axis=1)  # (count,)
        i = int(distance.argmin())
        if distance[i] >= DISTINCT_COUNTS:
            return "distinct", -1
        return ("copy" if self._copies[i] < self.max_copies else "duplicate"), i

    def take(self, counts: np.ndarray) -> str:
        """Records a sample kept by the session; returns what it is ('distinct', 'copy' or 'duplicate')."""
        kind, i = self.judge(counts)
        if kind == "distinct":
            if self.count == len(self._distinct):
                self._distinct = np.concatenate([self._distinct, np.empty_like(self._distinct)])
            self._distinct[self.count] = np.asarray(counts, np.float64)[self._used]
            self._copies.append(0)
        elif kind == "copy":
            self._copies[i] += 1
        return kind


def copies_of(counts: np.ndarray, excluded: Iterable[int] = (), max_copies: int = MAX_COPIES) -> np.ndarray:
    """Per sample of counts (N, 6) in the order taken: whether it is a near-copy of an earlier one (N,) bool."""
    near = NearCopies(excluded, max_copies)
    return np.array([near.take(c) != "distinct" for c in np.asarray(counts)], bool).reshape(-1)
