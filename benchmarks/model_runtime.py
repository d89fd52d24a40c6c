"""Runtime figures of the exported model (``make bench``): ONNX latency, export time, parity, size."""

from __future__ import annotations

import time

import numpy as np
from shapesense.host.registry import SHIPPED_BASE_MODEL
from shapesense.models.evaluate import OnnxModel


def run_benchmark(quick: bool = False) -> dict:
    """Single-sample onnxruntime latency (1 thread), batched throughput, export time, torch parity."""
    import torch
    from shapesense.models import bundle
    from shapesense.models.export import export_onnx

    source = SHIPPED_BASE_MODEL if (SHIPPED_BASE_MODEL / "model.onnx").exists() else None
    if source is None:
        raise RuntimeError("no shipped base model in models/base (make base-model)")
    onnx_model = OnnxModel(source)
    session = onnx_model.session
    rng = np.random.default_rng(0)
    x1 = rng.normal(0, 1, (1, 6)).astype(np.float32)
    loaded = bundle.load(source)
    plain_bytes = export_onnx(loaded.model, inference_form=False)  # baseline: the training graph as it is
    plain = _session(plain_bytes)
    current_bytes = export_onnx(loaded.model)  # what adaptation exports now (the base was exported earlier)
    single = _single_call_s(session, x1, 500 if quick else 5000)
    single_plain = _single_call_s(plain, x1, 500 if quick else 5000)
    single_current = _single_call_s(_session(current_bytes), x1, 500 if quick else 5000)
    torch_ms = _torch_batch_ms(loaded.model, 5 if quick else 15)
    batch = rng.normal(0, 1, (64, 6)).astype(np.float32)
    batched = []
    for _ in range(20 if quick else 200):
        t = time.perf_counter()
        session.run(None, {"strain": batch})
        batched.append(time.perf_counter() - t)
    exports = []
    for _ in range(2 if quick else 5):
        t = time.perf_counter()
        export_onnx(loaded.model)
        exports.append(time.perf_counter() - t)
    x = rng.normal(0, 1, (1000, 6)).astype(np.float32)
    with torch.no_grad():
        reference = loaded.model(torch.from_numpy(x)).numpy()
    parity = float(np.abs(session.run(None, {"strain": x})[0] - reference).max())
    single_ms, plain_ms = np.array(single) * 1e3, np.array(single_plain) * 1e3
    return {
        "single_sample_ms": {
            "median": round(float(np.median(single_ms)), 4),
            "p99": round(float(np.percentile(single_ms, 99)), 4),
        },
        "training_graph_single_sample_ms": {
            "median": round(float(np.median(plain_ms)), 4),
            "p99": round(float(np.percentile(plain_ms, 99)), 4),
        },
        "current_export_single_sample_ms": round(float(np.median(single_current)) * 1e3, 4),
        "speedup_vs_training_graph": round(float(np.median(plain_ms) / np.median(single_ms)), 2),
        "graph_nodes": {
            "shipped": _nodes((source / "model.onnx").read_bytes()),
            "current_export": _nodes(current_bytes),
            "training_graph": _nodes(plain_bytes),
        },
        "torch_batch1120_ms": torch_ms,
        "batch64_ms_median": round(float(np.median(batched)) * 1e3, 4),
        "batch64_per_sample_us": round(float(np.median(batched)) * 1e6 / 64, 2),
        "export_s_median": round(float(np.median(exports)), 3),
        "parity_max_abs_mm_1000": parity,
        "onnx_bytes": (source / "model.onnx").stat().st_size,
        "weights_bytes": (source / "model.pt").stat().st_size,
    }


def _session(model: bytes):
    """A daemon-like session: 1 thread, no spinning."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])


def _single_call_s(session, x1: np.ndarray, calls: int) -> list[float]:
    """Seconds per single-sample call, after a warm-up."""
    for _ in range(200):
        session.run(None, {"strain": x1})
    times = []
    for _ in range(calls):
        t = time.perf_counter()
        session.run(None, {"strain": x1})
        times.append(time.perf_counter() - t)
    return times


def _torch_batch_ms(model, repeats: int) -> dict:
    """Median ms of one torch forward of 1120 samples (a Levenberg–Marquardt Jacobian's batch), training
    module against the inference form that adaptation runs."""
    import torch
    from shapesense.models.export import InferenceForm

    x = torch.from_numpy(np.random.default_rng(1).normal(0, 1, (1120, 6)).astype(np.float32))
    result = {}
    with torch.no_grad():
        for name, net in (("training_module", model.eval()), ("inference_form", InferenceForm(model).eval())):
            net(x)
            times = []
            for _ in range(repeats):
                t = time.perf_counter()
                net(x)
                times.append(time.perf_counter() - t)
            result[name] = round(float(np.median(times)) * 1e3, 2)
    result["speedup"] = round(result["training_module"] / result["inference_form"], 2)
    return result


def _nodes(model: bytes) -> int:
    """Node count of an ONNX graph."""
    import onnx

    return len(onnx.load_from_string(model).graph.node)


def summary(result: dict) -> str:
    """Human-readable lines for the terminal."""
    s = result["single_sample_ms"]
    return (
        f"onnxruntime 1 thread: single sample median {s['median']:.3f} ms, p99 {s['p99']:.3f} ms; batch of 64 "
        f"{result['batch64_ms_median']:.2f} ms ({result['batch64_per_sample_us']:.1f} µs/sample)\n"
        f"training graph (baseline, same run): median {result['training_graph_single_sample_ms']['median']:.3f} ms; "
        f"shipped graph {result['speedup_vs_training_graph']:.2f}× faster, nodes {result['graph_nodes']['shipped']} "
        f"vs {result['graph_nodes']['training_graph']}\n"
        f"the current export: single sample median {result['current_export_single_sample_ms']:.3f} ms, "
        f"nodes {result['graph_nodes']['current_export']}\n"
        f"torch, 1120 samples: training module {result['torch_batch1120_ms']['training_module']:.1f} ms, "
        f"inference form {result['torch_batch1120_ms']['inference_form']:.1f} ms "
        f"({result['torch_batch1120_ms']['speedup']:.2f}×)\n"
        f"export {result['export_s_median']:.2f} s; "
        f"max |torch - onnxruntime| {result['parity_max_abs_mm_1000']:.2e} mm; "
        f"ONNX {result['onnx_bytes'] / 1e6:.2f} MB, weights {result['weights_bytes'] / 1e6:.2f} MB"
    )
