"""Does meta-learning prepare the base for the method the product installs? (``shapesense bench --only meta_recal``)

Three bases trained alike on the twin's a (the quick preset: 12 epochs, 8 tasks × 5 inner steps every 5
batches; the paper's 25 × 15 with the recalibration inner loop would take about 3 h here): no meta-learning,
meta-learning with the paper's decoder inner loop, and with the recalibration inner loop
(`--meta-inner recal`: a 6 × 6 + offset recalibration plus the decoder subset, what `recal+*` adapt).
Each is then adapted with `recal+residual`, `recal` and `auto` on 170 samples of b, c, d and 6 random
patches (untared, 1000 held-out samples each, as in benchmarks/adaptation.py). Models are cached in bench/cache.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
from shapesense.benchmarks import adaptation as ab
from shapesense.benchmarks import paper_table
from shapesense.models.base_runtime import BaseRuntime
from shapesense.models.fits import fit_methods
from shapesense.models.network import ModelConfig
from shapesense.models.selection import select_and_fit

SAMPLES = 170
VARIANTS = {"no meta": None, "meta, decoder inner loop": "decoder", "meta, recal inner loop": "recal"}


def _base(inner: str | None, data_a) -> object:
    """A quick-preset base with the given inner loop (None: no meta-learning), cached."""
    from shapesense.models.train import preset, train

    cfg = preset("quick", meta=inner is not None)
    if cfg.meta:
        cfg.meta.inner = inner
    key = hashlib.sha256(json.dumps([data_a.content_hash(), cfg.to_dict(), ModelConfig().to_dict()]).encode())
    key = key.hexdigest()[:12]
    out = paper_table.CACHE / "models" / f"quick-{inner or 'nometa'}-{key}"
    if not (out / "card.json").exists():
        print(f"   training the quick base, inner loop {inner} ...", flush=True)
        train(data_a, out, cfg, ModelConfig(), resume=True, progress=False)
    return BaseRuntime(out)


def run_benchmark(quick: bool = False) -> dict:
    """Trains (or loads) the three bases and adapts each on every patch."""
    data_a = paper_table.paper_dataset("a", *(paper_table.QUICK_DATA if quick else {"a": (6400, 1)})["a"])
    bases = {name: _base(inner, data_a) for name, inner in VARIANTS.items()}
    from shapesense.sim.physics.sensor_array import builtin_array

    fresh_a = ab.cached_dataset(builtin_array("a"), 1500, 99)
    patches = ab.patches(True)[: 5 if quick else 9]
    rows: dict = {name: {"base_a": None, "arrays": {}} for name in bases}
    for name, b in bases.items():
        rows[name]["base_a"] = ab.point_error(b(b.norm.inputs(fresh_a.strain_counts)), fresh_a.points_mm)
    for i, params in enumerate(patches):
        data = ab.cached_dataset(params, 510 + ab.HELD_OUT, 500 + i)
        for name, b in bases.items():
            x_all, y_all = b.norm.inputs(data.strain_counts), data.points_mm
            x, y, xt, yt = x_all[:SAMPLES], y_all[:SAMPLES], x_all[510:], y_all[510:]
            fitted = fit_methods(("recal", "recal+residual"), b, x, y)
            form, record = select_and_fit(b, x, y)
            rows[name]["arrays"][params.array_id] = {
                **{m: ab.point_error(f.predict(xt), yt) for m, f in fitted.items()},
                "auto": ab.point_error(form.predict(xt), yt),
                "winner": record["winner"],
            }
        done = ", ".join(f"{n} {rows[n]['arrays'][params.array_id]['auto']:.3f}" for n in bases)
        print(f"   {params.array_id}: auto {done}", flush=True)
    for row in rows.values():
        for m in ("recal", "recal+residual", "auto"):
            row[f"median_{m}"] = round(float(np.median([a[m] for a in row["arrays"].values()])), 4)
    result = {"samples": SAMPLES, "a_samples": len(data_a), "variants": rows}
    result["table_markdown"] = table_markdown(result)
    return result


def table_markdown(r: dict) -> str:
    """Medians over the patches per base."""
    lines = [
        f"| base (quick preset, {r['a_samples']} samples of a) | error on a | recal | recal+residual | auto "
        f"(median over patches, {r['samples']} samples) |",
        "|---|---|---|---|---|",
    ]
    for name, row in r["variants"].items():
        lines.append(
            f"| {name} | {row['base_a']:.3f} | {row['median_recal']:.3f} | {row['median_recal+residual']:.3f} | "
            f"{row['median_auto']:.3f} |"
        )
    return "\n".join(lines)


def summary(result: dict) -> str:
    """The table for the terminal."""
    return result["table_markdown"]
