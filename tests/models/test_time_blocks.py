"""Held-out verification by whole stretches of a session (models/time_blocks.py)."""

from __future__ import annotations

import numpy as np
import pytest
from shapesense.models import time_blocks as tb


def test_whole_stretches_are_held_out_with_a_gap_to_every_training_sample():
    times = np.sort(np.random.default_rng(0).uniform(0, 120, 900))  # a 2-minute session at ~8 samples/s
    train, test = tb.block_split(times, seed=1)
    assert len(np.intersect1d(train, test)) == 0 and 0.08 < len(test) / len(times) < 0.15
    held = np.unique(tb.blocks_of(times[test], tb.BLOCK_S))
    assert len(held) >= tb.MIN_TEST_BLOCKS
    for b in held:  # every sample of a held-out block is held out: whole stretches, never single frames
        assert set(np.flatnonzero(tb.blocks_of(times, tb.BLOCK_S) == b)) <= set(test)
    gaps = np.abs(times[train][:, None] - times[test][None, :]).min(axis=1)
    assert gaps.min() > tb.BUFFER_S  # no training sample is a neighbour of a held-out one
    assert not np.array_equal(test, tb.block_split(times, seed=2)[1])  # seeded


def test_a_short_session_gets_shorter_blocks_and_a_too_short_one_is_refused():
    times = np.arange(0, 3.0, 1 / 15)  # a test's 3-second recording
    train, test = tb.block_split(times)
    assert len(test) >= 2 and len(train) > 20
    assert tb.block_length(times) == pytest.approx(3.0 / tb.MIN_BLOCKS, rel=0.05)
    with pytest.raises(ValueError, match="blocks"):
        tb.block_split(np.array([0.0, 0.0, 0.0]))


def test_folds_keep_each_block_whole_and_are_even():
    groups = np.repeat(np.arange(23), 7)
    fold = tb.block_folds(groups, 5, seed=0)
    for g in np.unique(groups):
        assert len(set(fold[groups == g])) == 1
    sizes = np.bincount(fold)
    assert len(sizes) == 5 and sizes.max() - sizes.min() <= 7


def test_the_figure_s_uncertainty_is_the_spread_of_the_held_out_blocks():
    times = np.concatenate([np.linspace(0, 3, 30), np.linspace(40, 43, 30), np.linspace(80, 83, 30)])
    errors = np.concatenate([np.full(30, 0.1), np.full(30, 0.2), np.full(30, 0.3)])
    got = tb.block_errors(errors, times, 4.0)
    assert got["blocks"] == 3 and got["mean_mm"] == pytest.approx(0.2)
    assert got["standard_error_mm"] == pytest.approx(0.1 / np.sqrt(3))
