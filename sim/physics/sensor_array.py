"""Gauges, bridges and HX711 conversion of the twin, with the per-array variations that make patches differ.

Strain of a gauge: ε = (t/2)·κ_n + ε_m on the bottom face, κ_n the surface curvature along the gauge axis
and ε_m the mid-surface's membrane stretch along it (non-zero only for doubly curved shapes), averaged over
the gauge's 10.7 × 2.9 mm grid. Quarter bridge: V_out/V_exc = GF·ε/4. HX711 at gain 128: full scale
±0.5·V_exc/128, mapped to ±2^23 counts. See sim/README.md.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from shapesense.host import protocol_constants as pc
from shapesense.sim.physics import plate

CHANNELS = 6
GAUGE_LENGTH_MM = 10.7
GAUGE_WIDTH_MM = 2.9
GAUGE_FACTOR = 2.0
HX711_GAIN = 128
HX711_FULL_SCALE = 1 << 23  # counts at +0.5 V_exc / gain
COUNTS_PER_STRAIN = GAUGE_FACTOR / 4 / (0.5 / HX711_GAIN) * HX711_FULL_SCALE  # counts per unit strain


@dataclass
class ArrayParams:
    """One physical sensor array: layout, per-channel variation and noise. Round-trips through JSON."""

    array_id: str = "a"
    radius_mm: float = 14.0  # gauge centres on this circle around the plate centre
    first_angle_deg: float = 0.0  # gauge 0's position angle from the long (s) axis; others every 60°
    orientation: str = "radial"  # gauge axis "radial" or "tangential" to the circle
    gain: list[float] = field(default_factory=lambda: [1.0] * CHANNELS)  # glue and transfer, × GF
    offset_counts: list[float] = field(default_factory=lambda: [0.0] * CHANNELS)
    position_error_mm: list[list[float]] = field(default_factory=lambda: [[0.0, 0.0]] * CHANNELS)
    angle_error_deg: list[float] = field(default_factory=lambda: [0.0] * CHANNELS)
    crosstalk: list[list[float]] = field(default_factory=lambda: np.eye(CHANNELS).tolist())  # rows: outputs
    noise_counts: float = 60.0  # white noise, counts rms (HX711 at 80 samples/s: about 50)
    drift_counts_per_s: float = 2.0  # random-walk drift rate, counts rms per sqrt(s)
    gauge_factor_tolerance: float = 0.01  # ±1 % gauge factor spread (drawn per channel in gain)

    def to_json(self) -> str:
        """The parameters as JSON text."""
        return json.dumps(asdict(self), indent=1)

    @classmethod
    def from_json(cls, text: str) -> ArrayParams:
        """Parses parameters written by to_json (unknown keys are an error)."""
        return cls(**json.loads(text))

    @classmethod
    def load(cls, path: Path) -> ArrayParams:
        """Reads a parameter file."""
        return cls.from_json(Path(path).read_text())


def make_array(array_id: str, seed: int, severity: float, offset_rms_counts: float | None = None) -> ArrayParams:
    """Draws an array whose variations scale with `severity` (0: the reference design).

    Bridge offsets have rms `offset_rms_counts` (default 40 000 · severity, a trimmed bench build).
    """
    rng = np.random.default_rng(seed)
    gf = 1 + rng.uniform(-0.01, 0.01, CHANNELS)
    gain = gf * np.exp(rng.normal(0, 0.18 * severity, CHANNELS))
    mix = np.eye(CHANNELS) + rng.normal(0, 0.06 * severity, (CHANNELS, CHANNELS)) * (1 - np.eye(CHANNELS))
    return ArrayParams(
        array_id=array_id,
        gain=gain.round(4).tolist(),
        offset_counts=rng.normal(0, offset_rms_counts or 40_000 * severity, CHANNELS).round(0).tolist(),
        position_error_mm=rng.normal(0, 1.2 * severity, (CHANNELS, 2)).round(3).tolist(),
        angle_error_deg=rng.normal(0, 6.0 * severity, CHANNELS).round(2).tolist(),
        crosstalk=mix.round(4).tolist(),
        noise_counts=60.0 * (1 + severity),
    )


# The built-in arrays: a is the reference; b differs mildly; c and d strongly (see sim/README.md).
# (seed, severity, bridge offset rms in counts): a was trimmed on the bench; b carries the paper's gauge
# resistance spread, within ±0.4 Ω of the average for 350 Ω gauges (uniform: rms 0.4/√3 Ω, i.e. 0.23 / 350 / 4
# of the bridge excitation, about 0.35 M counts); c and d add bonding pre-strain of about 0.2 % (2–3 M counts).
# Calibrated against the paper (see sim/README.md): untared, the shipped base is off by about 2.8× its own
# error on b (paper 6.25 / 2.21 mm) and 8–9× on c and d (paper 23 / 2.21 mm).
GAUGE_OHMS, OHM_SPREAD = 350.0, 0.4  # the paper's gauges: within ±0.4 Ω of their average
OHM_SPREAD_COUNTS = OHM_SPREAD / np.sqrt(3) / GAUGE_OHMS * COUNTS_PER_STRAIN / GAUGE_FACTOR
BUILTIN_SEVERITY = {
    "a": (11, 0.15, None),
    "b": (22, 0.6, OHM_SPREAD_COUNTS),
    "c": (33, 1.6, 2.5e6),
    "d": (44, 1.8, 3.0e6),
}


PRESTRAIN_COUNTS_PER_SEVERITY = 2.5e6  # bonding pre-strain rms per unit of severity above b's 0.6 (c: 2.5 M at 1.6)


def random_array(seed: int, severity: float) -> ArrayParams:
    """A new patch drawn as the built-in arrays are: `make_array` at this severity, with bridge offsets of the
    gauge resistance spread (as b) plus bonding pre-strain growing with the severity above b's (as c, d).
    Its id is `r<seed>-s<severity>`."""
    if not 0.0 <= severity <= 5.0:
        raise ValueError(f"severity {severity} is outside 0..5 (built-in arrays: a 0.15, b 0.6, c 1.6, d 1.8)")
    prestrain = PRESTRAIN_COUNTS_PER_SEVERITY * max(0.0, severity - 0.6)
    offset_rms = float(np.hypot(OHM_SPREAD_COUNTS, prestrain))
    return make_array(f"r{seed}-s{severity:g}", 1000 + seed, severity, offset_rms)


def builtin_array(array_id: str) -> ArrayParams:
    """One of the built-in arrays a, b, c, d."""
    if array_id not in BUILTIN_SEVERITY:
        raise ValueError(f"unknown array {array_id!r}: built-in arrays are {', '.join(BUILTIN_SEVERITY)}")
    seed, severity, offset_rms = BUILTIN_SEVERITY[array_id]
    return make_array(array_id, seed, severity, offset_rms)


def gauge_layout(params: ArrayParams) -> tuple[np.ndarray, np.ndarray]:
    """Gauge centres (6, 2) in mm and axis angles (6,) in rad, with this array's placement errors."""
    position_angle = np.deg2rad(params.first_angle_deg + 60.0 * np.arange(CHANNELS))
    centres = params.radius_mm * np.stack([np.cos(position_angle), np.sin(position_angle)], axis=1)
    centres = centres + np.asarray(params.position_error_mm)
    axis = position_angle + (np.pi / 2 if params.orientation == "tangential" else 0.0)
    return centres, axis + np.deg2rad(params.angle_error_deg)


GAUGE_GRID = (5, 3)  # points along and across a gauge's grid over which its strain is averaged
_GRID_U = np.linspace(-0.5, 0.5, GAUGE_GRID[0]) * GAUGE_LENGTH_MM  # along the gauge axis
_GRID_V = np.linspace(-0.5, 0.5, GAUGE_GRID[1]) * GAUGE_WIDTH_MM  # across it


def gauge_strains(deformation: plate.Deformation, params: ArrayParams) -> np.ndarray:
    """Bottom-face strain of each gauge, averaged over its grid: (6,).

    Bending, (t/2)·κ_n, plus the mid-surface's membrane stretch along the gauge axis (doubly curved shapes).
    """
    centres, axis = gauge_layout(params)
    c, d = np.cos(axis)[:, None, None], np.sin(axis)[:, None, None]
    u, v = _GRID_U[None, :, None], _GRID_V[None, None, :]
    s = centres[:, 0, None, None] + u * c - v * d  # (6, 5, 3)
    t = centres[:, 1, None, None] + u * d + v * c
    angle = np.broadcast_to(axis[:, None, None], s.shape)
    kappa = plate.normal_curvature(deformation, s, t, angle)
    bottom = (plate.PLATE_THICKNESS_MM / 2) * kappa + plate.membrane_strain(deformation, s, t, angle)
    return bottom.mean(axis=(1, 2))


class Electronics:
    """Bridges and HX711s of one array: strain to counts, with offset, cross-talk, noise and drift."""

    def __init__(self, params: ArrayParams, rng: np.random.Generator):
        self.params = params
        self.rng = rng
        self.drift = np.zeros(CHANNELS)
        self._gain = np.asarray(params.gain)
        self._mix = np.asarray(params.crosstalk)
        self._offset = np.asarray(params.offset_counts)

    def counts(self, strains: np.ndarray, dt_s: float = 0.0125) -> np.ndarray:
        """HX711 counts (int, clipped to 24 bits) for strains (N, 6) taken dt_s apart: (N, 6)."""
        strains = np.atleast_2d(strains)
        n = len(strains)
        steps = self.rng.normal(0, self.params.drift_counts_per_s * np.sqrt(dt_s), (n, CHANNELS))
        drift = self.drift + np.cumsum(steps, axis=0)
        self.drift = drift[-1]
        ideal = (strains * self._gain) @ self._mix.T * COUNTS_PER_STRAIN
        noisy = ideal + self._offset + drift + self.rng.normal(0, self.params.noise_counts, (n, CHANNELS))
        return np.clip(np.rint(noisy), pc.ADC_MIN_COUNTS, pc.ADC_MAX_COUNTS).astype(np.int32)
