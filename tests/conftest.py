"""Session set-up: work that only waits for the CPU starts in the background as soon as its tests are
collected, and runs beside the other tests on the second core:

- the firmware soak (tests/firmware/test_firmware_hx711.py), whose test runs last;
- the firmware-in-the-loop tests' 30-simulated-second run (tests/firmware/test_firmware_in_the_loop.py);
- the commissioning tests' rendered session video (tests/calibration/test_commissioning.py), about a minute of
  rendering, ready by the time those tests start.
"""

from __future__ import annotations

import pytest

SOAK_TEST = "test_a_simulated_minute_with_spread_oscillators_has_no_wrong_value"
SOAK_KEY = pytest.StashKey[object]()
VIDEO_KEY = pytest.StashKey[object]()
LONG_RUN_KEY = pytest.StashKey[object]()


BACKGROUND_MODULES = ("test_firmware_in_the_loop", "test_commissioning")  # run late: their work runs meanwhile


@pytest.hookimpl(trylast=True)  # after -m and -k have deselected: deselected tests start nothing
def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list) -> None:
    """Starts the background work of the selected tests now, and orders the tests so that it overlaps
    the others: the modules that wait for it after the rest, the soak's test last."""

    def rank(item) -> int:
        if item.name == SOAK_TEST:
            return len(BACKGROUND_MODULES) + 1
        name = item.module.__name__
        return BACKGROUND_MODULES.index(name) + 1 if name in BACKGROUND_MODULES else 0

    items.sort(key=rank)  # stable: the order within each group stays
    if config.option.collectonly:
        return
    modules = {item.module.__name__ for item in items}
    if "test_commissioning" in modules:
        from test_commissioning import start_video

        config.stash[VIDEO_KEY] = start_video()
    if "test_firmware_in_the_loop" in modules:
        from test_firmware_in_the_loop import start_long_run

        config.stash[LONG_RUN_KEY] = start_long_run()
    if any(item.name == SOAK_TEST for item in items):
        from test_firmware_hx711 import start_soak

        config.stash[SOAK_KEY] = start_soak()
