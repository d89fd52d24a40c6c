"""Session set-up: the firmware soak (tests/test_firmware_hx711.py) starts as soon as it is collected, runs
beside the other tests on the second core, and its test runs last."""

from __future__ import annotations

import pytest

SOAK_TEST = "test_a_simulated_minute_with_spread_oscillators_has_no_wrong_value"


@pytest.hookimpl(trylast=True)  # after -m and -k have deselected: a deselected soak never starts
def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list) -> None:
    """Moves the soak's test to the end and starts its simulation now."""
    soak = [item for item in items if item.name == SOAK_TEST]
    if not soak:
        return
    items[:] = [item for item in items if item.name != SOAK_TEST] + soak
    from test_firmware_hx711 import start_soak

    config.stash[SOAK_KEY] = start_soak()


SOAK_KEY = pytest.StashKey[object]()
