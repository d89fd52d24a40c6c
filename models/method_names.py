"""The adaptation methods' names: the one list every command, `auto` and the benchmarks read (no torch here,
so a command line can offer them without importing the fits; the fits are models/adapt_methods.py)."""

from __future__ import annotations

METHODS = ("paper", "recal", "recal+decoder", "recal+residual", "ridge", "mlp")
# What `auto` cross-validates. `paper` and `recal+decoder` stay methods (`--method`) but not candidates:
# over 23 twin patches × 50/170/510 samples (`shapesense bench --only adaptation`) `paper` was never the best
# on held-out data and `recal+decoder` never beat `recal+residual` at 170 or 510 samples, while their blends
# won selection by chance at 50 samples (10 % regret) and their fine-tunes cost 0.9 s of auto.
AUTO_CANDIDATES = ("recal", "recal+residual", "ridge", "mlp")
FROM_SCRATCH = ("ridge", "mlp")
# The methods that fine-tune the network need torch (models/adapt_methods.py); the others are numpy and
# onnxruntime (models/fits.py), so commissioning and `auto` run without torch.
TORCH_METHODS = ("paper", "recal+decoder")
CHOICES = ("auto", *METHODS)  # what `--method` takes
