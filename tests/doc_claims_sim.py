"""The twin's doc in numbers: sim/README.md (tests/doc_claim.py)."""

from __future__ import annotations

import inspect

from doc_claim import Claim, asserted_constant, module

SIM = "sim/README.md"


def _default(function, name: str) -> float:
    """A function's default for one parameter."""
    return inspect.signature(function).parameters[name].default


def claims() -> list[Claim]:
    """Every claim of sim/README.md."""
    plate, motion, sensors = (
        module("sim.physics.plate"),
        module("sim.physics.motion"),
        module("sim.physics.sensor_array"),
    )
    device, renderer, rig = (
        module("sim.devices.virtual_device"),
        module("sim.render.renderer"),
        module("sim.render.stereo_rig"),
    )
    physics_test, render_test = "tests/sim/test_twin_physics.py", "tests/sim/test_stereo_render.py"
    h, cols, rows = plate.GRID_SPACING_MM, plate.GRID_COLUMNS, plate.GRID_ROWS
    board = renderer.CALIBRATION_BOARD
    prestrain = sensors.BUILTIN_SEVERITY["c"][2] / sensors.COUNTS_PER_STRAIN  # c's bonding pre-strain, rms
    return [
        Claim(SIM, "(a new random shape every 1.5 s", lambda: (motion.HOLD_S,), "motion.HOLD_S"),
        Claim(SIM, "past 2 s the clock jumps", lambda: (device.MAX_CATCH_UP_S,), "virtual_device.MAX_CATCH_UP_S"),
        Claim(
            SIM,
            "PVC plate 65 × 53 × 0.6 mm",
            lambda: (plate.PLATE_LENGTH_MM, plate.PLATE_WIDTH_MM, plate.PLATE_THICKNESS_MM),
            "plate.py",
        ),
        Claim(
            SIM,
            "on a 4 × 5 grid, spacing h = 12 mm, centred (spans 48 × 36 mm)",
            lambda: (rows, h, (cols - 1) * h, (rows - 1) * h),
            "host/point_grid.py",
        ),
        Claim(SIM, "L = 32.5 mm", lambda: (plate.BEND_GRADIENT_LENGTH_MM,), "plate.BEND_GRADIENT_LENGTH_MM"),
        Claim(SIM, "| combined | 0.6 × the terms", lambda: (plate.COMBINED_SCALE,), "plate.COMBINED_SCALE"),
        Claim(
            SIM,
            "(0.67 % strain on the bottom face)",
            lambda: (100 * plate.PLATE_THICKNESS_MM / 2 / plate.MIN_RADIUS_MM,),
            "half the thickness over the tightest radius",
        ),
        Claim(SIM, "the tightest radius stays 45 mm", lambda: (plate.MIN_RADIUS_MM,), "plate.MIN_RADIUS_MM"),
        Claim(SIM, "(tabulated at 0.05 mm", lambda: (plate.MAPPING_STEP_MM,), "plate.MAPPING_STEP_MM"),
        Claim(
            SIM,
            "neighbour distances stay within 1 % of h at level 5",
            lambda: tuple(100 * v for v in asserted_constant(physics_test, "NEIGHBOUR_STRETCH")),
            "what test_twin_physics.py asserts",
        ),
        Claim(SIM, "A real 0.6 mm plate", lambda: (plate.PLATE_THICKNESS_MM,), "plate.py"),
        Claim(
            SIM,
            "on a circle of radius 14 mm",
            lambda: (_default(sensors.ArrayParams, "radius_mm"),),
            "ArrayParams.radius_mm",
        ),
        Claim(
            SIM,
            "averaged over the 10.7 × 2.9 mm grid at 5 × 3 points",
            lambda: (sensors.GAUGE_LENGTH_MM, sensors.GAUGE_WIDTH_MM, sensors.GAUGE_GRID[0]),
            "sensor_array.py",
        ),
        Claim(
            SIM,
            "gauge factor 2 (± 1 % per gauge)",
            lambda: (100 * _default(sensors.ArrayParams, "gauge_factor_tolerance"),),
            "ArrayParams.gauge_factor_tolerance",
        ),
        Claim(
            SIM,
            "(about 1.07 × 10⁶ counts per 0.1 % strain)",
            lambda: (sensors.COUNTS_PER_STRAIN * 1e-3 / 1e6, 0.1),
            "sensor_array.COUNTS_PER_STRAIN",
        ),
        Claim(SIM, "6 × 6 cross-talk matrix", lambda: (sensors.CHANNELS,), "sensor_array.CHANNELS"),
        Claim(
            SIM,
            "within ±0.4 Ω of the average for 350 Ω gauges (read as uniform: rms 0.23 Ω",
            lambda: (sensors.OHM_SPREAD, sensors.GAUGE_OHMS, sensors.OHM_SPREAD / 3**0.5),
            "sensor_array.OHM_SPREAD, GAUGE_OHMS",
        ),
        Claim(SIM, "a bonding pre-strain of about 0.2 %", lambda: (100 * prestrain,), "c's pre-strain in counts"),
        Claim(SIM, "(its ±0.4 Ω read as a uniform spread", lambda: (sensors.OHM_SPREAD,), "sensor_array.OHM_SPREAD"),
        Claim(
            SIM,
            "two 1280 × 720 cameras, f ≈ 1050 px (±1 %)",
            lambda: (
                _default(rig.default_rig, "width"),
                _default(rig.default_rig, "focal_px"),
                100 * rig.FOCAL_SPREAD,
            ),
            "stereo_rig.default_rig",
        ),
        Claim(SIM, "60 mm baseline", lambda: (_default(rig.default_rig, "baseline_mm"),), "stereo_rig.default_rig"),
        Claim(
            SIM,
            "(patch: x along 65 mm, y along 53 mm",
            lambda: (plate.PLATE_LENGTH_MM, plate.PLATE_WIDTH_MM),
            "plate.py",
        ),
        Claim(
            SIM,
            "the patch sits about 190 mm in front",
            lambda: (_default(rig.patch_pose, "distance_mm"),),
            "stereo_rig.patch_pose",
        ),
        Claim(
            SIM,
            "the patch's checker has 12 mm squares whose 5 × 4 inner corners are the 20 feature points (the outer"
            " squares are cut by the plate's edge at 8.5 mm); the calibration board has 9 × 6 inner corners of 10 mm"
            " and a 10 mm white margin",
            lambda: (
                h,
                cols,
                plate.PLATE_LENGTH_MM / 2 - (cols - 1) / 2 * h,
                board.corners[0],
                board.square_mm,
                board.half_extent[0] - (abs(board.first_corner[0]) + board.square_mm),
            ),
            "renderer.PATCH_BOARD, CALIBRATION_BOARD",
        ),
        Claim(SIM, "sampled on a 0.5 mm mesh", lambda: (renderer.MESH_STEP_MM,), "renderer.MESH_STEP_MM"),
        Claim(SIM, "Gaussian lens blur (σ 0.5–1.2 px)", lambda: renderer.BLUR_PX, "renderer.BLUR_PX"),
        Claim(
            SIM,
            "median corner error under 0.1 px against the truth; `calibrateCamera` on rendered board views recovers f"
            " within 1 % and k1 within 0.03, RMS under 0.15 px",
            lambda: (
                *asserted_constant(render_test, "CORNER_MEDIAN_PX"),
                100 * asserted_constant(render_test, "CALIBRATION_RMS_PX, FOCAL_WITHIN, K1_WITHIN")[1],
                asserted_constant(render_test, "CALIBRATION_RMS_PX, FOCAL_WITHIN, K1_WITHIN")[0],
            ),
            "what test_stereo_render.py asserts",
        ),
        Claim(
            SIM,
            "one frame holds left | right (2560 × 720)",
            lambda: (2 * _default(rig.default_rig, "width"),),
            "two views side by side",
        ),
    ]
