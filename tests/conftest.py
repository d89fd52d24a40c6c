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


@pytest.hookimpl(trylast=True)  # after -m and -k have deselected: deselected tests start nothing
def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list) -> None:
    """Moves the soak's test to the end and starts the background work of the selected tests now."""
    if config.option.collectonly:
        return
    if any(item.module.__name__ == "test_commissioning" for item in items):
        from test_commissioning import start_video

        config.stash[VIDEO_KEY] = start_video()
    if any(item.module.__name__ == "test_firmware_in_the_loop" for item in items):
        from test_firmware_in_the_loop import start_long_run

        config.stash[LONG_RUN_KEY] = start_long_run()
    soak = [item for item in items if item.name == SOAK_TEST]
    if not soak:
        return
    items[:] = [item for item in items if item.name != SOAK_TEST] + soak
    from test_firmware_hx711 import start_soak

    config.stash[SOAK_KEY] = start_soak()
