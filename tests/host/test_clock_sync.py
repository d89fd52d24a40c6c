"""The device→host clock sync (host/clock_sync.py): the fit under a concurrent writer, wraps, reconnections,
and the mapping the daemon serves (CLOCK)."""

from __future__ import annotations

import sys
import threading

import numpy as np
import pytest
from shapesense.host.clock_sync import WRAP_US, ClockSync


def _hammer(sync, stop: threading.Event) -> None:
    t = 2.0
    for _ in range(50000):  # what a link thread does, far faster
        if stop.is_set():
            return
        t += 0.001
        sync.add(t, t + 0.0004, int(t * 1e6) % WRAP_US)


def fits_under_a_concurrent_writer(sync) -> int:
    """Fits while another thread adds round trips; the number of fits that failed."""
    for k in range(10):
        sync.add(k * 0.2, k * 0.2 + 0.001, int(k * 0.2e6))
    stop = threading.Event()
    writer = threading.Thread(target=_hammer, args=(sync, stop))
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible: the race shows within a few fits
    failures = 0
    try:
        writer.start()
        fits = 0
        while writer.is_alive():
            fits += 1
            try:
                sync.uncertainty_s()
                if fits % 10 == 0:
                    sync.fit()
                    sync.mapping()
            except ValueError:  # "operands could not be broadcast together with shapes (1186,) (1187,)"
                failures += 1
    finally:
        stop.set()
        writer.join()
        sys.setswitchinterval(interval)
    return failures


@pytest.mark.slow
def test_the_fit_never_sees_half_added_round_trips():
    assert fits_under_a_concurrent_writer(ClockSync()) == 0
    assert fits_under_a_concurrent_writer(ClockSync(window=300)) == 0


def test_offset_and_drift_are_recovered_and_wraps_unwrapped():
    sync = ClockSync()
    rng = np.random.default_rng(0)
    start_us = WRAP_US - 3_000_000  # wraps 3 s in
    for k in range(60):
        mcu_s = k * 0.2
        host = 1000.0 + mcu_s * (1 + 300e-6)  # 300 ppm fast
        rtt = 0.001 + rng.exponential(0.002)
        sync.add(host - rtt / 2, host + rtt / 2, int(start_us + mcu_s * 1e6) % WRAP_US)
    mapping = sync.mapping()
    raw = (start_us + np.array([1.0, 5.0, 11.0]) * 1e6).astype(np.int64) % WRAP_US
    assert mapping.to_host(raw) == pytest.approx(1000.0 + np.array([1.0, 5.0, 11.0]) * (1 + 300e-6), abs=2e-4)
    assert mapping.rate == pytest.approx(1 + 300e-6, abs=2e-5) and mapping.round_trips == 60


def test_a_window_keeps_only_recent_round_trips_and_too_few_is_a_clear_error():
    sync = ClockSync(window=5)
    with pytest.raises(ValueError, match="at least two"):
        sync.mapping()
    for k in range(20):
        sync.add(k, k + 0.001, k * 1_000_000)
    assert len(sync) == 5 and sync.mapping().round_trips == 5


def test_a_few_round_trips_with_late_answers_map_by_the_fast_ones():
    # the first second of a connection on a busy host: 6 round trips, 3 answered late (the device's or the
    # host's thread starved: its PONG is stamped late and arrives late, the middle of the trip is not its time)
    sync = ClockSync()
    for k, late_s in enumerate((0.0, 0.02, 0.0, 0.015, 0.025, 0.0)):
        send = 50.0 + 0.2 * k
        mcu_s = 0.2 * k + 0.0005 + late_s  # the MCU clock starts at host 50 s; answered after 0.5 ms + lateness
        sync.add(send, send + 0.001 + late_s, int(mcu_s * 1e6))
    mapping = sync.mapping()
    later = np.array([1.2, 1.3, 1.45])  # frames just after the last round trip, MCU seconds
    assert np.abs(mapping.to_host((later * 1e6).astype(np.int64)) - (50.0 + later)).max() < 0.002
