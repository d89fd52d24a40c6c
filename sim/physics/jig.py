"""The twin's bending jig: a patch pressed onto a former (calibration/jig/formers.py), placed as a technician places it.

A press is the former's arc band seen from the patch (a plate `arc` term, sim/physics/plate.py), moved by the
press's placement error: the patch is rotated by α and offset by o within the jig's tolerance, so in its own
frame the arc runs along φ − α and its band starts n·o earlier. Contact is imperfect: the pressed patch
follows the arc at 98–100 % of its curvature (a thin plate springs back a little between the press points)
and its ends lift off the former over up to EDGE_LIFT_MM from each edge (straight there). A patch laid on
but not pressed follows it at 20–60 %; one upside down sees the former mirrored (the gauge face up): the
arc runs along 180° − φ with the opposite curvature.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapesense.calibration.jig.formers import Former, Jig
from shapesense.host import model_card as mc
from shapesense.sim.physics import plate

EDGE_LIFT_MM = 6.0  # the patch's ends leave the former over up to this length from each edge
CONFORMITY = (0.98, 1.0)  # fraction of the former's curvature a pressed patch follows
LOOSE_CONFORMITY = (0.2, 0.6)  # a patch laid on the former but not pressed


@dataclass(frozen=True)
class Placement:
    """How one press sits: rotation (deg) and offset (mm) of the patch in the pocket, and its contact."""

    rotation_deg: float = 0.0
    offset_mm: tuple[float, float] = (0.0, 0.0)
    conformity: float = 1.0
    edge_lift_mm: tuple[float, float] = (0.0, 0.0)
    upside_down: bool = False

    @staticmethod
    def draw(rng: np.random.Generator, tolerance: dict, pressed: bool = True, upside_down: bool = False) -> Placement:
        """A random placement within the tolerance: rotation uniform in ±rotation_deg, offset uniform in a
        disc of offset_mm, contact as in the module doc."""
        radius = tolerance["offset_mm"] * np.sqrt(rng.uniform())
        angle = rng.uniform(0, 2 * np.pi)
        return Placement(
            float(rng.uniform(-1, 1) * tolerance["rotation_deg"]),
            (float(radius * np.cos(angle)), float(radius * np.sin(angle))),
            float(rng.uniform(*(CONFORMITY if pressed else LOOSE_CONFORMITY))),
            (float(rng.uniform(0, EDGE_LIFT_MM)), float(rng.uniform(0, EDGE_LIFT_MM))),
            upside_down,
        )


def pressed_deformation(former: Former, placement: Placement, thickness_mm: float = 0.6) -> plate.Deformation:
    """The plate deformation of a patch on `former` placed as `placement` says."""
    if former.flat:
        return plate.Deformation("jig", 0, ())
    kappa = former.curvature(thickness_mm) * placement.conformity
    phi_former = np.deg2rad(former.direction_deg)
    n = np.array([np.cos(phi_former), np.sin(phi_former)])
    shift = float(n @ np.asarray(placement.offset_mm))  # the band starts this much earlier in the patch's u
    phi = phi_former - np.deg2rad(placement.rotation_deg)
    u1, u2 = former.band()
    u1, u2 = u1 - shift, u2 - shift
    if placement.upside_down:  # gauge face up: mirrored about the patch's short axis, curvature reversed
        phi, kappa = np.pi - phi, -kappa
    half = plate.PLATE_LENGTH_MM / 2 * abs(np.cos(phi)) + plate.PLATE_WIDTH_MM / 2 * abs(np.sin(phi))
    lift_low, lift_high = placement.edge_lift_mm
    u1, u2 = max(u1, -half + lift_low), min(u2, half - lift_high)  # the ends leave the former
    if u1 >= u2:
        return plate.Deformation("jig", 0, ())
    return plate.Deformation("jig", 0, (("arc", float(kappa), (float(phi), float(u1), float(u2))),))


def press_schedule(jig: Jig, presses: int, rng: np.random.Generator, tolerance: dict | None = None) -> list:
    """[(former, placement)] for a session: every former `presses` times, in the guide's order."""
    tolerance = tolerance or jig.tolerance
    return [(f, Placement.draw(rng, tolerance)) for f in jig.press_order(presses)]


class JigTechnician:
    """A motion for the virtual device (`VirtualPatch(motion=...)`): a technician following the jig guide.

    From `start_s` on, each scheduled press is held for `hold_s` seconds, then the patch is lifted and moved
    to the next former over `move_s` seconds (an eased blend through a flat handling pose). Before start_s
    and after the last press the patch lies flat. `at(t)` gives the deformation at time t (the patch's clock).
    """

    def __init__(self, schedule: list, hold_s: float, move_s: float, start_s: float = 0.0):
        self.schedule = schedule
        self.hold_s, self.move_s, self.start_s = hold_s, move_s, start_s
        self._shapes = [plate.FieldCache(pressed_deformation(f, p)) for f, p in schedule]
        self._flat = plate.FieldCache(plate.FLAT)

    @property
    def end_s(self) -> float:
        """When the last press ends."""
        return self.start_s + len(self.schedule) * (self.hold_s + self.move_s)

    def at(self, t_s: float) -> plate.Deformation:
        """The deformation at time t_s."""
        since = t_s - self.start_s
        period = self.hold_s + self.move_s
        k = int(since // period) if since >= 0 else -1
        if k < 0 or k >= len(self._shapes):
            return plate.FLAT
        phase = since - k * period
        if phase < self.move_s:  # lifting off the last former (or the bench) and onto this one
            previous = self._shapes[k - 1] if k > 0 else self._flat
            half = self.move_s / 2
            if phase < half:
                return plate.Blend.of(previous, self._flat, 0.5 - 0.5 * np.cos(np.pi * phase / half))
            return plate.Blend.of(self._flat, self._shapes[k], 0.5 - 0.5 * np.cos(np.pi * (phase - half) / half))
        return self._shapes[k].deformation  # held: the press itself (one term: mapped isometrically)


def record_presses(
    params, schedule: list, seed: int, hold_s: float = 2.0, move_s: float = 4.0, rate_hz: float = 80.0
) -> np.ndarray:
    """What the session records for each scheduled press on array `params`: the mean counts (P, 6) of the
    readings of its hold's second half (the guide averages once the patch has settled), with the array's
    noise and drift running through the whole session."""
    from shapesense.sim.physics.sensor_array import Electronics, gauge_strains

    electronics = Electronics(params, np.random.default_rng(seed))
    frames = max(int(hold_s * rate_hz), 2)
    means = []
    for former, placement in schedule:
        strain = gauge_strains(pressed_deformation(former, placement), params)
        counts = electronics.counts(np.repeat(strain[None], frames, axis=0), 1 / rate_hz)
        means.append(counts[frames // 2 :].mean(axis=0))
        electronics.counts(np.zeros((int(move_s * rate_hz), 6)), 1 / rate_hz)  # the drift goes on between presses
    return np.array(means)


def record_reference(base_dir, jig_path=None, presses: int | None = None, seed: int = 20) -> dict:
    """Records the reference patch (array a, the base model's) on every former of the jig, `presses` times
    each with its own placement error, and writes the recording into the base model's card."""
    from shapesense.calibration.jig.fit import Presses
    from shapesense.models import model_files
    from shapesense.sim.physics.sensor_array import builtin_array

    jig = Jig.load(jig_path)
    schedule = press_schedule(jig, presses or jig.presses, np.random.default_rng(seed))
    counts = record_presses(builtin_array("a"), schedule, seed + 1, jig.hold_s, jig.move_s)
    doc = Presses(np.array([f.id for f, _ in schedule]), counts).to_dict()
    doc["source"] = f"twin array a, seed {seed}, tolerance {jig.tolerance}"
    doc["jig"] = jig.fingerprint()
    model_files.update_card(base_dir, {mc.JIG_REFERENCE: doc})
    return doc
