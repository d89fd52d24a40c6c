"""Runtime figures of the exported model (``make bench``): ONNX latency, export time, parity, size."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from shapesense.models.evaluate import OnnxModel

SHIPPED = Path(__file__).resolve().parent / "base"


def run_benchmark(quick: bool = False) -> dict:
    """Single-sample onnxruntime latency (1 thread), batched throughput, export time, torch parity."""
    import torch
    from shapesense.models import bundle
    from shapesense.models.export import export_onnx

    source = SHIPPED if (SHIPPED / "model.onnx").exists() else None
    if source is None:
        raise RuntimeError("no shipped base model in models/base (make base-model)")
    onnx_model = OnnxModel(source)
    session = onnx_model.session
    rng = np.random.default_rng(0)
    x1 = rng.normal(0, 1, (1, 6)).astype(np.float32)
    for _ in range(200):
        session.run(None, {"strain": x1})
    single = []
    for _ in range(500 if quick else 5000):
        t = time.perf_counter()
        session.run(None, {"strain": x1})
        single.append(time.perf_counter() - t)
    batch = rng.normal(0, 1, (64, 6)).astype(np.float32)
    batched = []
    for _ in range(20 if quick else 200):
        t = time.perf_counter()
        session.run(None, {"strain": batch})
        batched.append(time.perf_counter() - t)
    loaded = bundle.load(source)
    exports = []
    for _ in range(2 if quick else 5):
        t = time.perf_counter()
        export_onnx(loaded.model)
        exports.append(time.perf_counter() - t)
    x = rng.normal(0, 1, (1000, 6)).astype(np.float32)
    with torch.no_grad():
        reference = loaded.model(torch.from_numpy(x)).numpy()
    parity = float(np.abs(session.run(None, {"strain": x})[0] - reference).max())
    single_ms = np.array(single) * 1e3
    return {
        "single_sample_ms": {
            "median": round(float(np.median(single_ms)), 4),
            "p99": round(float(np.percentile(single_ms, 99)), 4),
        },
        "batch64_ms_median": round(float(np.median(batched)) * 1e3, 4),
        "batch64_per_sample_us": round(float(np.median(batched)) * 1e6 / 64, 2),
        "export_s_median": round(float(np.median(exports)), 3),
        "parity_max_abs_mm_1000": parity,
        "onnx_bytes": (source / "model.onnx").stat().st_size,
        "weights_bytes": (source / "model.pt").stat().st_size,
    }


def summary(result: dict) -> str:
    """Human-readable lines for the terminal."""
    s = result["single_sample_ms"]
    return (
        f"onnxruntime 1 thread: single sample median {s['median']:.3f} ms, p99 {s['p99']:.3f} ms; batch of 64 "
        f"{result['batch64_ms_median']:.2f} ms ({result['batch64_per_sample_us']:.1f} µs/sample)\n"
        f"export {result['export_s_median']:.2f} s; "
        f"max |torch - onnxruntime| {result['parity_max_abs_mm_1000']:.2e} mm; "
        f"ONNX {result['onnx_bytes'] / 1e6:.2f} MB, weights {result['weights_bytes'] / 1e6:.2f} MB"
    )
