"""Held-out verification by whole stretches of a session: time blocks, never neighbours of training samples.

A commissioning session is one slow motion: a frame and the next are almost the same shape, so a random
split puts a near-copy of every held-out sample in the training set and reports the error of recall, not
of the patch (8× too low in a technician's run). Here the samples, in time order, are cut into blocks of
BLOCK_S seconds; a seeded tenth of the blocks (at least MIN_TEST_BLOCKS) is held out whole, and training
samples within BUFFER_S of a held-out one are dropped from both. Cross-validation that picks the method
(models/selection.py) folds by the same blocks. A session shorter than MIN_BLOCKS blocks (a test's
seconds-long recording) gets MIN_BLOCKS shorter blocks and a buffer shortened in proportion.
"""

from __future__ import annotations

import numpy as np

BLOCK_S = 4.0  # a block: about one bend of a hand, up and back
BUFFER_S = 1.0  # training samples this near a held-out one are left out of both
TEST_FRACTION = 0.1
MIN_TEST_BLOCKS = 2
MIN_BLOCKS = 20


def block_length(times_s: np.ndarray, block_s: float = BLOCK_S) -> float:
    """The block length used for a session: block_s, or shorter to make MIN_BLOCKS of a short session."""
    times_s = np.asarray(times_s, np.float64)
    span = float(times_s.max() - times_s.min()) if len(times_s) else 0.0
    return max(min(block_s, span / MIN_BLOCKS), 1e-6)


def blocks_of(times_s: np.ndarray, length_s: float) -> np.ndarray:
    """Block index (B,) of each sample: which length_s stretch of the clock its time falls in (any subset of a
    session gets the same blocks)."""
    return np.floor(np.asarray(times_s, np.float64) / length_s).astype(np.int64)


def block_split(times_s: np.ndarray, seed: int = 0, block_s: float = BLOCK_S) -> tuple[np.ndarray, np.ndarray]:
    """(training indices, held-out indices): whole blocks held out, a BUFFER_S gap to the training samples."""
    length = block_length(times_s, block_s)
    names, block = np.unique(blocks_of(times_s, length), return_inverse=True)  # pauses take no number
    count = len(names)
    if count < MIN_TEST_BLOCKS + 2:
        raise ValueError(
            f"the session spans {count} blocks of {length:.3g} s: at least {MIN_TEST_BLOCKS + 2} are needed to hold"
            " whole stretches out (collect for longer)"
        )
    held = max(MIN_TEST_BLOCKS, int(round(TEST_FRACTION * count)))
    test_blocks = np.random.default_rng(seed).choice(count, held, replace=False)
    test = np.isin(block, test_blocks)
    times_s = np.asarray(times_s, np.float64)
    test_times = np.sort(times_s[test])
    i = np.clip(np.searchsorted(test_times, times_s), 1, len(test_times) - 1)
    nearest = np.minimum(np.abs(times_s - test_times[i - 1]), np.abs(times_s - test_times[i]))
    train = ~test & (nearest > BUFFER_S * length / BLOCK_S)
    return np.flatnonzero(train), np.flatnonzero(test)


def block_folds(groups: np.ndarray, folds: int, seed: int) -> np.ndarray:
    """Seeded fold index (B,) of every sample, whole groups (blocks) to a fold, folds as even in samples as can be."""
    groups = np.asarray(groups)
    names, sizes = np.unique(groups, return_counts=True)
    order = np.random.default_rng(seed).permutation(len(names))
    load = np.zeros(folds, np.int64)
    fold_of_group = {}
    for k in sorted(order, key=lambda k: -sizes[k]):  # largest groups first, each to the lightest fold
        f = int(np.argmin(load))
        fold_of_group[names[k]] = f
        load[f] += sizes[k]
    return np.array([fold_of_group[g] for g in groups], np.int64)


def block_errors(per_sample_mm: np.ndarray, times_s: np.ndarray, length_s: float) -> dict:
    """Mean error and its standard error over the held-out blocks (each block one measurement; None for one)."""
    block = blocks_of(times_s, length_s)
    means = np.array([per_sample_mm[block == b].mean() for b in np.unique(block)])
    spread = float(np.std(means, ddof=1) / np.sqrt(len(means))) if len(means) > 1 else None  # None: one block
    return {
        "mean_mm": float(per_sample_mm.mean()),
        "standard_error_mm": spread,
        "blocks": len(means),
        "block_s": round(float(length_s), 3),
    }
