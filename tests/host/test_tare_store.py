"""The daemon's stored tares (host/tare_store.py), on real files."""

from __future__ import annotations

import stat

import numpy as np
from shapesense.host.tare_store import TareStore


def test_a_tare_is_kept_per_patch_atomically_private_and_never_under_an_unsafe_name(tmp_path):
    store = TareStore(tmp_path / "state")
    store.save("P1", np.arange(6.0))
    assert store.load("P1").tolist() == list(range(6)) and store.load("P2") is None
    assert stat.S_IMODE((tmp_path / "state" / "tare-P1.json").stat().st_mode) == 0o640  # not world-readable
    store.save("", np.ones(6))  # a patch without an id
    assert (tmp_path / "state" / "tare-unnamed.json").exists() and store.load("").tolist() == [1.0] * 6
    assert store.path("../etc") is None and store.load("../etc") is None  # an unsafe id keeps nothing
    (tmp_path / "state" / "tare-P3.json").write_text('{"tare_counts": [1, 2]}')
    assert store.load("P3") is None  # not six counts
    store.clear("P1")
    assert store.load("P1") is None and TareStore(None).load("P1") is None
