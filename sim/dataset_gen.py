"""Simulated datasets: random deformations of the twin's plate read through one sensor array."""

from __future__ import annotations

import numpy as np
from shapesense.models.dataset import Dataset
from shapesense.sim.physics import plate
from shapesense.sim.physics.sensor_array import ArrayParams, Electronics, gauge_strains

SAMPLE_PERIOD_S = 1 / 80  # HX711 at 80 samples/s
# Bumped whenever the twin's physics changes what a seed generates (caches of generated data key on it).
# 1: bending strain only; 2: membrane stretch of doubly curved shapes, exact isometric pull-in of one bend or lift.
PHYSICS_VERSION = 2


def generate(
    params: ArrayParams, samples: int, seed: int, flat_fraction: float = 0.03, faults: list | None = None
) -> Dataset:
    """`samples` labelled samples of array `params`; the same seed gives the same dataset.

    faults: GaugeFaults (sim/physics/gauge_faults.py) applied along the samples' timestamps; a timed-out channel
    repeats its last reading, as the firmware's frames do, and the metadata lists the faults.
    """
    rng = np.random.default_rng(seed)
    electronics = Electronics(params, np.random.default_rng(seed + 1_000_003))
    families = list(plate.FAMILIES)
    strains = np.zeros((samples, 6))
    points = np.zeros((samples, 20, 3))
    family = np.zeros(samples, np.int8)
    level = np.zeros(samples, np.int8)
    for i in range(samples):
        if rng.random() < flat_fraction:
            deformation = plate.FLAT
            family[i], level[i] = -1, 0
        else:
            deformation = plate.random_deformation(rng)
            family[i], level[i] = families.index(deformation.family), deformation.level
        strains[i] = gauge_strains(deformation, params)
        points[i] = plate.feature_points(deformation)
    counts = electronics.counts(strains, SAMPLE_PERIOD_S)
    if faults:
        from shapesense.sim.physics.gauge_faults import FaultState

        state = FaultState(faults, params.offset_counts, np.random.default_rng(seed + 2_000_003))
        counts = np.array([state.apply(i * SAMPLE_PERIOD_S, row)[0] for i, row in enumerate(counts)])
    metadata = {
        "source": "twin",
        "physics_version": PHYSICS_VERSION,
        "seed": seed,
        "families": families,
        "array": params.to_json(),
    }
    if faults:
        metadata["gauge_faults"] = [vars(f) | {"duration_s": str(f.duration_s)} for f in faults]
    return Dataset(counts, points, np.arange(samples) * SAMPLE_PERIOD_S, params.array_id, family, level, metadata)
