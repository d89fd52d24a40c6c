"""The real firmware against HX711 emulations with the imperfections of real chips (sim/firmware/hx711_model.h):
each chip on its own oscillator, clocking a converting chip spoils its next value, line faults mid-stream.

Every fresh reading must be a new conversion of its chip, in order (`SimRun.wrong_values`), and every read
exactly 25 PD_SCK pulses: a chip that sees a pulse while it is not ready counts it (`busy_edges`).
"""

from __future__ import annotations

import numpy as np
import pytest
from shapesense.benchmarks.firmware import SOAK_CLOCK_SPREAD, SOAK_PHASE_SEED
from shapesense.host import protocol as p
from shapesense.sim.firmware.board import ChipFaults, Injection, run_for, start_run

pytestmark = pytest.mark.firmware
START = Injection.command(0.2, p.start_command())
BOOT_TIMEOUT_S = 0.2  # a chip lost before the rate is measured: CHANNEL_TIMEOUT_PERIODS of 10/s (firmware/README.md)
# Half a simulated minute: the closest pair of these clocks (−5 % and −3.7 %) beats once a second, so every
# phase of every pair against the others and the firmware's loop comes round about 30 times. The 10-minute
# soak is `shapesense bench --only firmware` (benchmarks/firmware.py `soak`).
SOAK_S = 30.0
SOAK_SPREAD = SOAK_CLOCK_SPREAD  # within ±5 %, as real HX711 oscillators


def _rate(samples: list) -> float:
    span_s = (samples[-1].mcu_time_us - samples[0].mcu_time_us) / 1e6
    return (len(samples) - 1) / span_s


def _clean_reads(run) -> None:
    """No chip was clocked while converting and none got more than 25 pulses; nothing spoilt its gain; no
    conversion completed under a burst (`skipped`: the model then shifts out a mix of two values)."""
    for chip in run.stats["chips"]:
        assert chip["busy_edges"] == 0 and chip["overclocked"] == 0 and chip["wrong_gain"] == 0, chip
        assert chip["skipped"] == 0, chip


def start_soak():
    """Half a simulated minute with the six oscillators spread over ±5 % (tests/conftest.py starts it early)."""
    phases = list(np.random.default_rng(SOAK_PHASE_SEED).uniform(0, 12_500, 6))
    return start_run(SOAK_S + 0.5, injections=[START], chips=ChipFaults(spread=SOAK_SPREAD, phase_us=phases))


@pytest.fixture
def soak(request):
    """The soak started at collection, or one started now."""
    from conftest import SOAK_KEY

    return request.config.stash.get(SOAK_KEY, None) or start_soak()


def test_chips_in_step_at_power_up_that_drift_apart_stay_bit_exact():
    spread = [-0.005, 0.005, 0.002, -0.003, 0.004, -0.001]  # ±0.5 %: in step for 1 s, apart after 3 s
    run = run_for(12.0, injections=[START], chips=ChipFaults(spread=spread, phase_us=[1000.0] * 6))
    samples = run.samples()
    assert not run.wrong_values()
    _clean_reads(run)
    assert p.frames_lost(samples) == 0
    assert _rate(samples) == pytest.approx(80 * 0.995, rel=0.005)  # the slowest chip's rate
    assert sum(s.fresh_mask == 0x3F for s in samples) >= 0.99 * len(samples)
    assert all(s.timeout_mask == 0 for s in samples)


def test_the_frame_rate_follows_the_slowest_chip_at_five_percent_spread():
    run = run_for(8.0, injections=[START], chips=ChipFaults(spread=[0.05, 0.04, -0.05, 0.0, 0.02, 0.03]))
    samples = run.samples()
    assert not run.wrong_values()
    _clean_reads(run)
    assert _rate(samples) == pytest.approx(80 * 0.95, rel=0.005)
    fast = run.stats["chips"][0]
    assert fast["overwritten"] > 0  # the 84/s chip's older conversion is replaced, never served twice


def _first_after(samples: list, t_s: float, condition) -> float:
    """Seconds from t_s to the first frame latched after it that meets the condition."""
    for s in samples:
        if s.mcu_time_us > t_s * 1e6 and condition(s):
            return s.mcu_time_us / 1e6 - t_s
    raise AssertionError(f"no frame after {t_s} s meets the condition")


def test_line_faults_are_flagged_within_100_ms_and_cleared_when_the_chip_recovers():
    faults = ChipFaults(
        spread=[-0.01, 0.02, 0.0, 0.03, -0.02, 0.01], alive=[(2, 3.0)], stuck_low=[(4, 4.0)], release=[(4, 5.0)]
    )
    run = run_for(6.5, injections=[START], dead={2: 2.0}, chips=faults)
    samples = run.samples()
    assert not run.wrong_values()  # the healthy channels stay exact throughout
    dead, short = 1 << 2, 1 << 4
    # DOUT stuck high (dead or unplugged): timed out; the others keep streaming at their rate
    assert _first_after(samples, 2.0, lambda s: s.timeout_mask & dead) < 0.1
    while_dead = [s for s in samples if 2.1e6 < s.mcu_time_us < 3.0e6]
    assert all(s.timeout_mask == dead and s.fresh_mask == 0x3F & ~dead for s in while_dead)
    assert _rate(while_dead) == pytest.approx(80 * 0.98, rel=0.003)
    # reconnected: 4 periods of settling, then fresh again (its first value, maybe spoilt meanwhile, dropped)
    assert _first_after(samples, 3.0, lambda s: s.fresh_mask & dead and not s.timeout_mask) < 0.1
    # DOUT stuck low (shorted): timeout and saturated both set, never fresh, reading held
    assert _first_after(samples, 4.0, lambda s: s.timeout_mask & s.saturated_mask & short) < 0.1
    while_short = [s for s in samples if 4.1e6 < s.mcu_time_us < 5.0e6]
    assert all(s.timeout_mask == short and s.saturated_mask == short and not s.fresh_mask & short for s in while_short)
    assert len({s.readings[4] for s in while_short}) == 1
    assert _rate(while_short) == pytest.approx(80 * 0.99, rel=0.003)  # chip 4 was the slowest: now chip 0 is
    assert _first_after(samples, 5.0, lambda s: s.fresh_mask & short and not s.timeout_mask) < 0.1
    assert all(s.fresh_mask == 0x3F and not s.timeout_mask for s in samples if s.mcu_time_us > 5.2e6)
    assert p.frames_lost(samples) == 0


def test_a_chip_lost_in_the_first_second_is_timed_out_at_the_slow_rates_timeout():
    run = run_for(1.2, injections=[START], dead={2: 0.4})  # the rate is measured over the first second
    samples = run.samples()
    late = _first_after(samples, 0.4, lambda s: s.timeout_mask & (1 << 2))  # 2 periods of 10/s, not of 80/s
    assert BOOT_TIMEOUT_S - 0.05 < late < BOOT_TIMEOUT_S + 0.05, late
    assert all(s.fresh_mask == 0x3F & ~(1 << 2) for s in samples if s.mcu_time_us > (0.4 + late) * 1e6)


def test_half_a_simulated_minute_with_spread_oscillators_has_no_wrong_value(soak):
    run = soak.result(timeout_s=600)
    samples = run.samples()
    assert samples[-1].mcu_time_us - samples[0].mcu_time_us >= SOAK_S * 1e6
    assert not run.wrong_values()
    _clean_reads(run)
    assert p.frames_lost(samples) == 0 and run.decoder.stats.bad_frames == 0
    assert _rate(samples) == pytest.approx(80 * (1 + min(SOAK_SPREAD)), rel=0.002)
    assert sum(s.fresh_mask == 0x3F for s in samples) >= 0.99 * len(samples)
