"""Session set-up: work that only waits for the CPU starts in the background as soon as its tests are
collected, and runs beside the other tests on the second core:

- the firmware soak (tests/firmware/test_firmware_hx711.py), whose test runs last;
- the firmware-in-the-loop tests' 30-simulated-second run (tests/firmware/test_firmware_in_the_loop.py);
- the commissioning tests' rendered session video (tests/calibration/test_commissioning.py), about a minute of
  rendering, ready by the time those tests start.

Under pytest-xdist (`make test` runs workers that take one file at a time: `--dist loadfile
--no-loadscope-reorder`) a worker cannot know at collection which files it will get, so nothing starts
early: each fixture starts its work when its file's first test needs it; the files are handed out longest
first (`LONGEST_FIRST`), so that the background work overlaps the other workers' files instead of trailing
at the end. The tiny models the daemon tests train are shared by the workers through a folder of this run
(tests/daemon_helpers.py, `RUN_FOLDER_ENV`), made here by the first process, which the workers inherit.
"""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest

SOAK_TEST = "test_half_a_simulated_minute_with_spread_oscillators_has_no_wrong_value"
SOAK_KEY = pytest.StashKey[object]()
VIDEO_KEY = pytest.StashKey[object]()
LONG_RUN_KEY = pytest.StashKey[object]()
RUN_FOLDER_ENV = "SHAPESENSE_TEST_RUN_FOLDER"  # shared by the xdist workers of one run
RUN_FOLDER_KEY = pytest.StashKey[str]()

BACKGROUND_MODULES = ("test_firmware_in_the_loop", "test_commissioning")  # run late: their work runs meanwhile
# Under xdist, files are handed out in this order, longest first (seconds on this 2-core machine in brackets), then
# the rest: the longest-first rule keeps the workers' loads even, and the files with background work start
# early. A file missing here only runs later; the order changes no result.
LONGEST_FIRST = (
    "test_commissioning",  # [94, with the video]
    "test_firmware_hx711",  # [79, with the soak]
    "test_jig_commissioning",  # [65]
    "test_stereo_render",  # [48]
    "test_training",  # [48]
    "test_adaptation",  # [44]
    "test_daemon_hardening",  # [42]
    "test_firmware_in_the_loop",  # [41, with the long run]
    "test_view",  # [29]
    "test_daemon",  # [25]
    "test_stereo_calibration",  # [19]
    "test_ground_truth",  # [19]
    "test_cli",  # [13]
)


def pytest_configure(config: pytest.Config) -> None:
    """The run's shared folder, made by the first process (the xdist controller, or the only one)."""
    if RUN_FOLDER_ENV not in os.environ:
        os.environ[RUN_FOLDER_ENV] = tempfile.mkdtemp(prefix="shapesense-tests-")
        config.stash[RUN_FOLDER_KEY] = os.environ[RUN_FOLDER_ENV]


def pytest_unconfigure(config: pytest.Config) -> None:
    """Removes the run's shared folder, in the process that made it."""
    folder = config.stash.get(RUN_FOLDER_KEY, None)
    if folder:
        shutil.rmtree(folder, ignore_errors=True)
        os.environ.pop(RUN_FOLDER_ENV, None)


def _is_xdist_worker(config: pytest.Config) -> bool:
    """Whether this process is a pytest-xdist worker."""
    return hasattr(config, "workerinput")


@pytest.hookimpl(trylast=True)  # after -m and -k have deselected: deselected tests start nothing
def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list) -> None:
    """Starts the background work of the selected tests now, and orders the tests so that it overlaps
    the others: the modules that wait for it after the rest, the soak's test last. Under xdist: nothing
    starts now, and those modules come first (the module docstring)."""
    worker = _is_xdist_worker(config)

    def rank(item) -> int:
        name = item.module.__name__
        if worker:
            return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)
        if item.name == SOAK_TEST:
            return len(BACKGROUND_MODULES) + 1
        return BACKGROUND_MODULES.index(name) + 1 if name in BACKGROUND_MODULES else 0

    items.sort(key=rank)  # stable: the order within each group stays
    if config.option.collectonly or worker:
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
