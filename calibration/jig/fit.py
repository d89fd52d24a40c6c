"""Jig commissioning's fit: from presses on the formers to an adapted model, with no camera.

Two things are known about every press: the reference patch's readings on the same former (recorded once
with the base model, `jig_reference` in its card) and the former's shape (calibration/jig/formers.py). Candidates:

| candidate | what is fitted |
|---|---|
| `map` | a 6 × 6 + offset least-squares map of this patch's tared, normalised readings onto the reference's |
|       | (ridge towards per-channel gains), then the frozen base: no shape labels at all |
| `map+shape` | the map, refined by Levenberg–Marquardt through the frozen base against the formers' shapes |
|             | (models/recalibration.py, the `recal` method of `shapesense adapt`) |
| `ridge` | from scratch: a quadratic ridge on the formers' shapes (what a sceptic fits first; the verdict's rule) |

Leaving one former out at a time (all its presses) scores each candidate on shapes it never saw; the best
is installed, and its left-out error is the verification.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapesense.calibration.jig.formers import Jig, pressed_points
from shapesense.host import model_card as mc
from shapesense.host.inference import tared_counts

MAP_RIDGE = 1e-2  # pull of the map towards the per-channel gains, relative to the presses' input variance
CANDIDATES = ("map", "map+shape")


@dataclass
class Presses:
    """A session's accepted presses: which former (P,) and the mean counts of each hold (P, 6)."""

    former_ids: np.ndarray
    counts: np.ndarray

    def rest(self, jig: Jig) -> np.ndarray:
        """The patch's rest reading: the mean of its presses on the flat former (6,)."""
        flat = self.former_ids == jig.flat_former.id
        if not flat.any():
            raise ValueError(f"no press on the flat former ({jig.flat_former.name}): the session has no tare")
        return self.counts[flat].mean(axis=0)

    def to_dict(self) -> dict:
        """JSON-ready values."""
        return {"former_ids": self.former_ids.tolist(), "counts": np.round(self.counts, 1).tolist()}

    @staticmethod
    def from_dict(doc: dict) -> Presses:
        """Inverse of to_dict."""
        return Presses(np.asarray(doc["former_ids"], int), np.asarray(doc["counts"], np.float64).reshape(-1, 6))


def reference_inputs(card: dict, jig: Jig, norm) -> dict[int, np.ndarray]:
    """The reference patch's mean normalised, tared input (6,) on each former, from the base model's card."""
    doc = card.get(mc.JIG_REFERENCE)
    if not doc:
        raise ValueError(
            "the base model's card has no jig reference recording: record one with `shapesense jig reference`"
        )
    if doc.get("jig") != jig.fingerprint():
        raise ValueError(
            f"the base model's jig reference was recorded on another jig (fingerprint {doc.get('jig')}, this jig"
            f" {jig.fingerprint()}): record it again on this one"
        )
    ref = Presses.from_dict(doc)
    rest = ref.rest(jig)
    x = norm.inputs(tared_counts(ref.counts, rest, norm.rest))
    return {int(k): x[ref.former_ids == k].mean(axis=0) for k in np.unique(ref.former_ids)}


def fit_map(x_new: np.ndarray, x_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A (6, 6), b (6,)) minimising |A x_new + b − x_ref|² + λ|A − D|² over presses (P, 6) each.

    D is the diagonal map of per-channel gains fitted first (each channel on its own): a patch differs from
    the reference mostly in its gauges' gains, so where the presses leave directions undetermined (formers
    skipped for saturation) the map falls back on the gains rather than on the identity.
    """
    centred, centred_ref = x_new - x_new.mean(axis=0), x_ref - x_ref.mean(axis=0)
    gains = (centred * centred_ref).sum(axis=0) / np.maximum((centred**2).sum(axis=0), 1e-9)  # (6,)
    features = np.concatenate([x_new, np.ones((len(x_new), 1))], axis=1)  # (P, 7)
    penalty = MAP_RIDGE * len(x_new) * max(float(x_new.var(axis=0).mean()), 1e-6) * np.eye(7)
    penalty[6, 6] = 0.0
    prior = np.concatenate([np.diag(gains), np.zeros((1, 6))])  # (7, 6)
    weights = np.linalg.solve(features.T @ features + penalty, features.T @ x_ref + penalty @ prior)  # (7, 6)
    return weights[:6].T, weights[6]


class JigFit:
    """Fits the candidates on a session's presses and scores them by leaving formers out."""

    def __init__(self, base, jig: Jig, presses: Presses):
        """base: the base model (models/base_runtime.BaseRuntime)."""
        self.base, self.jig, self.presses = base, jig, presses
        self.rest = presses.rest(jig)
        self.x = base.norm.inputs(tared_counts(presses.counts, self.rest, base.norm.rest))  # (P, 6)
        self.y = np.stack([pressed_points(jig.former(int(k)), jig.patch_mm[2]) for k in presses.former_ids])
        ref = reference_inputs(base.card, jig, base.norm)
        missing = sorted({int(k) for k in presses.former_ids} - set(ref))
        if missing:
            raise ValueError(f"the reference recording has no presses on former(s) {missing}")
        self.x_ref = np.stack([ref[int(k)] for k in presses.former_ids])  # (P, 6)

    def fit(self, candidate: str, keep: np.ndarray):
        """The candidate fitted on the presses `keep` (bool (P,)): a models/fitted.py form for the map
        candidates, a predictor function for the ridge."""
        from shapesense.models.fitted import Recalibrated
        from shapesense.models.recalibration import fit_recalibration

        a, b = fit_map(self.x[keep], self.x_ref[keep])
        if candidate == "map":
            return Recalibrated(self.base, a.astype(np.float32), b.astype(np.float32))
        if candidate == "map+shape":
            return Recalibrated(self.base, *fit_recalibration(self.base, self.x[keep], self.y[keep], start=(a, b)))
        if candidate == "ridge":  # the sceptic's fixed-alpha ridge (a predictor function)
            from shapesense.models import baselines

            return baselines.ridge(self.x[keep], self.y[keep])
        raise ValueError(f"unknown jig candidate {candidate!r}")

    def predict(self, fitted, x: np.ndarray) -> np.ndarray:
        """Points (B, 20, 3) mm for normalised inputs x (B, 6) of a fitted candidate."""
        return np.asarray(fitted(x)) if callable(fitted) else fitted.predict(x)

    def left_out_errors(self, candidate: str) -> dict[int, float]:
        """Per former: the mean point error (mm) on its presses when fitted without them."""
        errors = {}
        for k in np.unique(self.presses.former_ids):
            out = self.presses.former_ids == k
            fitted = self.fit(candidate, ~out)
            pred = self.predict(fitted, self.x[out])
            errors[int(k)] = float(np.linalg.norm(pred - self.y[out], axis=-1).mean())
        return errors

    def base_errors(self) -> dict[int, float]:
        """Per former: the frozen base's error on its presses, tared (what the patch got before)."""
        distance = np.linalg.norm(self.base(self.x) - self.y, axis=-1).mean(axis=1)
        return {
            int(k): float(distance[self.presses.former_ids == k].mean()) for k in np.unique(self.presses.former_ids)
        }
