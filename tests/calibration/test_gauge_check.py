"""The gauge check of commissioning (calibration/gauge_check.py): what stops a collection and what does not."""

from __future__ import annotations

import time

import numpy as np
import pytest
from shapesense.calibration.collect import Session
from shapesense.calibration.strain_recorder import StrainRecorder
from shapesense.sim.devices.virtual_device import VirtualPatch

SEED = 7


@pytest.mark.slow
def test_the_gauge_check_flags_a_gauge_that_fails_while_collecting_and_spares_one_left_out(tmp_path):
    from shapesense.calibration.gauge_check import GaugeCheck, GaugeCheckError
    from shapesense.sim.devices.virtual_device import Faults
    from shapesense.sim.physics.gauge_faults import GaugeFault

    stuck = Faults(gauges=[GaugeFault("stuck", 2, 1.5, 2e6), GaugeFault("noise", 5, 0.0, 3e4)])
    check, spared = GaugeCheck(), GaugeCheck(excluded=(2, 5))
    with VirtualPatch(tmp_path / "tty", seed=SEED, faults=stuck) as patch:
        recorder = StrainRecorder(str(tmp_path / "tty")).start()
        recorder.samples.check = check
        time.sleep(max(0.0, 3.2 - (time.monotonic() - patch._t0)))
        recorder.samples.check = spared
        time.sleep(1.0)
        recorder.stop()
    assert set(check.failures) == {2, 5} and check.failures[2][0] == "stuck" and check.failures[5][0] == "noisy"
    assert check.failures[2][1] - patch._t0 > 1.5  # flagged after the fault began (how fast: the health bench)
    with pytest.raises(GaugeCheckError, match="gauge 2 is stuck.*--exclude-gauge 2 --exclude-gauge 5"):
        check.raise_if_failing()
    spared.raise_if_failing()  # the same failures, left out: no error
    assert spared.frames > 50 and "left out: 2, 5" in spared.summary()


def test_a_gauge_failure_drops_the_unsaved_samples_since_it_began(tmp_path):
    session = Session.open(tmp_path / "s")
    for i in range(60):  # 50 saved as a chunk, 10 not yet
        session.add(np.zeros(6), np.zeros((20, 3)), float(i))
    assert session.saved == 50
    assert session.discard_since(55.0) == 5 and session.times[-1] == 54.0
    assert session.discard_since(10.0) == 5 and len(session.counts) == 50  # saved samples are kept


def test_a_gauge_driven_to_the_adcs_limit_by_a_tight_bend_does_not_stop_collection():
    from shapesense.calibration.gauge_check import GaugeCheck
    from shapesense.host.protocol_constants import ADC_MAX_COUNTS

    def clipped(check):  # gauge 4 at the limit from 1 s on, for 3 s, the others near their tares
        rng = np.random.default_rng(0)
        for k in range(320):
            counts = rng.normal(0, 60, 6)
            counts[4] = ADC_MAX_COUNTS if k >= 80 else counts[4]
            check.add(counts.astype(int).tolist(), 0, (1 << 4) if k >= 80 else 0, k / 80)
        return check

    assert clipped(GaugeCheck()).failures[4][0] == "saturated"  # in the flat hold: a short, collection refused
    collecting = GaugeCheck()
    collecting.collecting = True  # the flat hold passed: its bridge is sound, a bend took it there
    assert clipped(collecting).failures == {}


def test_while_collecting_a_gauge_must_stay_failed_to_stop_collection():
    from shapesense.calibration.gauge_check import CONFIRM_S, GaugeCheck

    def stream(check, still_s, total_s=14.0):  # gauge 2 reads one value for still_s while the others move
        rng = np.random.default_rng(1)
        for k in range(int(total_s * 80)):
            t = k / 80
            counts = 2e5 * np.sin(t + np.arange(6)) + rng.normal(0, 60, 6)
            if 1.0 <= t < 1.0 + still_s:
                counts[2] = 12345
            check.add(counts.astype(int).tolist(), 0, 0, t)
        return check

    def collecting():
        check = GaugeCheck()
        check.collecting = True
        return check

    assert stream(GaugeCheck(), 3.0).failures[2][0] == "stuck"  # in the flat hold: at once
    assert stream(collecting(), 3.0).failures == {}  # a few seconds, then it follows the patch again
    lost = stream(collecting(), 12.0).failures  # a lost bond stays stuck
    assert lost[2][0] == "stuck" and 1.0 <= lost[2][1] < 1.0 + 12.0 - CONFIRM_S  # dated from when it began
