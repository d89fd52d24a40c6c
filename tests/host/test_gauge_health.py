"""Gauge failures on the twin (sim/physics/gauge_faults.py) and the daemon's health per channel
(host/gauge_health.py)."""

from __future__ import annotations

import numpy as np
import pytest
from shapesense.benchmarks import gauge_health
from shapesense.host.gauge_health import GaugeHealth, fourth_difference_noise
from shapesense.sim.physics.gauge_faults import ADC_MAX, FaultState, GaugeFault
from shapesense.sim.physics.sensor_array import builtin_array

OFFSETS = np.array([1e5, -2e5, 3e5, 0.0, 5e4, -5e4])


def _apply(fault: GaugeFault, seconds: float = 2.0, signal: float = 1e6) -> tuple[np.ndarray, np.ndarray]:
    """Counts (N, 6) and timeout masks (N,) of a 1 Hz sine on every channel with `fault` applied, at 80/s."""
    state = FaultState([fault], OFFSETS, np.random.default_rng(0))
    rows = [state.apply(t, OFFSETS + signal * np.sin(2 * np.pi * t)) for t in np.arange(int(80 * seconds)) / 80]
    return np.array([r[0] for r in rows]), np.array([r[1] for r in rows])


def test_each_twin_fault_does_what_its_table_says():
    counts, timeout = _apply(GaugeFault("open", 2, 1.0))
    assert not timeout[:80].any() and (timeout[80:] == 1 << 2).all()
    assert (counts[80:, 2] == counts[79, 2]).all()  # the firmware repeats the last reading of a timed-out chip
    counts, _ = _apply(GaugeFault("stuck", 1, 1.0, 1234.0))
    assert (counts[80:, 1] == 1234).all() and len(set(counts[:80, 1])) > 40
    counts, _ = _apply(GaugeFault("saturated", 3, 0.5))
    assert (counts[40:, 3] == ADC_MAX).all()
    clean, _ = _apply(GaugeFault("noise", 0, 9.0))  # never starts
    counts, _ = _apply(GaugeFault("noise", 0, 1.0, 2e4, duration_s=0.5))
    assert 1e4 < np.std(counts[80:120, 0] - clean[80:120, 0]) < 4e4 and (counts[120:, 0] == clean[120:, 0]).all()
    counts, _ = _apply(GaugeFault("drift", 5, 1.0, 1e5))
    assert counts[159, 5] - clean[159, 5] == pytest.approx(1e5 * (159 / 80 - 1), abs=2)
    _, timeout = _apply(GaugeFault("intermittent", 4, 0.0, 5.0), seconds=10)
    spells = np.flatnonzero(np.diff((timeout >> 4 & 1).astype(int)) == 1)
    assert 20 < len(spells) < 90 and ((timeout & ~(1 << 4)) == 0).all()
    counts, _ = _apply(GaugeFault("bond_loss", 2, 0.0, 0.3), seconds=3)
    assert np.abs(counts[-40:, 2] - OFFSETS[2]).max() < 1e6 * np.exp(-2.5 / 0.3) + 2  # only the offset is left
    assert GaugeFault.parse("noise:4@5=20000/3") == GaugeFault("noise", 4, 5.0, 20000.0, 3.0)
    with pytest.raises(ValueError, match="unknown gauge fault"):
        GaugeFault.parse("melted:1@2")


def test_the_noise_estimate_ignores_smooth_motion_and_finds_white_noise():
    t = np.arange(40)[:, None] / 80
    motion = 2e6 * np.sin(2 * np.pi * 1.0 * t)  # a large bend, once a second
    noise = np.random.default_rng(1).normal(0, 100, (40, 1))
    assert fourth_difference_noise(motion)[0] < 30 and fourth_difference_noise(motion * 0)[0] == 0
    assert 60 < fourth_difference_noise(motion + noise)[0] < 160


@pytest.mark.parametrize(
    ("kind", "value", "expected", "within_s"),
    [
        ("open", None, {"open"}, 0.05),
        ("stuck", None, {"stuck"}, 0.6),
        ("saturated", None, {"saturated"}, 0.2),  # a jump onto the limit: a bend gets there in steps
        ("noise", 3000.0, {"noisy"}, 1.0),
        ("intermittent", 3.0, {"intermittent", "open"}, 1.0),
        ("bond_loss", 0.5, {"stuck"}, 8.0),
    ],
)
def test_the_daemons_health_flags_each_failure_on_the_twin_in_time(kind, value, expected, within_s):
    tare = np.asarray(builtin_array("c").offset_counts, float)
    t, x, to, sat = gauge_health.frames(3.0 + within_s + 0.5, 40, [GaugeFault(kind, 2, 3.0, value)])
    states = gauge_health.replay(t, x, to, sat, tare)
    assert (states[t < 3.0] == "ok").all()  # nothing before the fault
    hits = np.flatnonzero((t >= 3.0) & np.isin(states[:, 2], list(expected)))
    assert len(hits) and t[hits[0]] - 3.0 <= within_s
    assert (np.delete(states, 2, axis=1)[t >= 3.0] == "ok").all()  # the other gauges stay ok


def test_a_shorted_gauge_on_a_flat_patch_is_seen_at_once():
    tare = np.asarray(builtin_array("c").offset_counts, float)
    t, x, to, sat = gauge_health.frames(4.0, 42, [GaugeFault("saturated", 1, 2.0)], rest_s=4.0)
    states = gauge_health.replay(t, x, to, sat, tare)
    assert (states[t < 2.0] == "ok").all() and (states[t > 2.55, 1] == "saturated").all()


def test_a_held_channel_is_no_reference_for_the_others_noise():
    # a flat patch whose gauges read white noise of 1, 3 and 4 times the default σ, gauge 1 at 8 times, and
    # gauges 2 and 3 open (their last reading held): 8 is far below 4 × the live gauges' median (3) and far
    # above 4 × the median with the two held gauges' zeros among them (1)
    rng = np.random.default_rng(3)
    held = (1 << 2) | (1 << 3)

    def final_states(sigmas: list[float]) -> list[str]:
        counts = 1e5 + rng.normal(0, 1, (80, 6)) * np.asarray(sigmas) * 150.0  # (80, 6): a second at 80/s
        counts[:, 2:4] = counts[0, 2:4]
        health = GaugeHealth()
        for i in range(len(counts)):
            states = health.update(counts[i : i + 1], [held], [0], i / 80.0)
        return states

    assert final_states([1, 8, 0, 0, 3, 4]) == ["ok", "ok", "open", "open", "ok", "ok"]
    assert final_states([1, 25, 0, 0, 3, 4])[1] == "noisy"  # 25 times: noisy against the live gauges too


def test_a_drifting_gauge_is_seen_with_the_patch_at_rest():
    tare = np.asarray(builtin_array("c").offset_counts, float)
    t, x, to, sat = gauge_health.frames(5.0, 41, [GaugeFault("drift", 4, 2.0, 4e4)], rest_s=5.0)
    states = gauge_health.replay(t, x, to, sat, tare)
    assert (states[t < 2.0] == "ok").all()
    assert (states[t > 3.2, 4] == "drifting").all()
    health = GaugeHealth()  # no tare known: drift cannot be told, and nothing is flagged for it
    assert all(health.update(x[i : i + 1], [0], [0], float(ti))[4] == "ok" for i, ti in enumerate(t))


@pytest.mark.slow
def test_a_healthy_patch_in_realistic_motion_raises_no_flag():
    tare = np.asarray(builtin_array("c").offset_counts, float)
    t, x, to, sat = gauge_health.frames(40.0, 7, [])
    states = gauge_health.replay(t, x, to, sat, tare)
    assert sat.any()  # array c clips in its strongest bends, and that alone is not a failing gauge
    assert (states == "ok").all(), {s: int((states == s).sum()) for s in np.unique(states)}


@pytest.mark.slow
def test_a_noise_burst_on_a_fast_moving_gauge_is_seen_within_a_second():
    tare = np.asarray(builtin_array("c").offset_counts, float)
    for channel in (2, 3, 5):  # the gauges moving most in these runs (steps of 40 000-200 000 counts a frame)
        burst = GaugeFault("noise", channel, 8.0, 3000.0)
        t, x, to, sat = gauge_health.frames(9.5, 40 + channel, [burst])
        states = gauge_health.replay(t, x, to, sat, tare)
        hits = np.flatnonzero((t >= 8.0) & (states[:, channel] == "noisy"))
        assert len(hits) and t[hits[0]] - 8.0 <= 1.0, channel
        assert (states[t < 8.0] == "ok").all()
