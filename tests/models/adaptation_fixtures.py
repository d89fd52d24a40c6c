"""The adaptation tests' shared fixtures: the shipped base in onnxruntime and in torch, a strongly different patch."""

from __future__ import annotations

import numpy as np
import pytest
from shapesense.host.registry import SHIPPED_BASE_MODEL
from shapesense.models import bundle
from shapesense.models.base_runtime import BaseRuntime
from shapesense.models.dataset import Dataset
from shapesense.sim import dataset_gen
from shapesense.sim.physics.sensor_array import builtin_array


@pytest.fixture(scope="module")
def base() -> BaseRuntime:
    return BaseRuntime(SHIPPED_BASE_MODEL)


@pytest.fixture(scope="module")
def torch_base() -> bundle.Bundle:
    return bundle.load(SHIPPED_BASE_MODEL)


@pytest.fixture(scope="module")
def patch_c() -> Dataset:
    return dataset_gen.generate(builtin_array("c"), 700, seed=5)


def xy(base: BaseRuntime, data: Dataset) -> tuple[np.ndarray, np.ndarray]:
    """Normalised inputs (B, 6) and points (B, 20, 3) mm of a dataset."""
    return base.norm.inputs(data.strain_counts), data.points_mm
