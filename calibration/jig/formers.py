"""The bending jig (calibration/jig/jig.json): its formers' surfaces and the shape a patch takes on each.

A former's top is flat, or a circular arc of radius |R| across a direction n (angle φ from the patch's long
side) over a band u1 < u < u2 of u = n·p, flat before the band (an "edge" former) and straight beyond it.
The patch's gauge face lies on the surface, so its mid-surface follows the arc at radius |R| ∓ t/2 (trough:
the centre of curvature above, the mid-surface nearer it). The patch is inextensible: it wraps the surface
isometrically, so its shape is exact geometry (no small-slope approximation). Shapes are in the patch's
own frame (tangent plane at its centre) relative to point 11, as everywhere else (host/point_grid.py).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from shapesense.host import point_grid

JIG_FILE = Path(__file__).with_name("jig.json")
BEND_KINDS = ("long", "short", "diagonal")  # formers that bend the whole patch: a cylinder across it


@dataclass(frozen=True)
class Former:
    """One former: flat when radius_mm is None; else an arc band along direction_deg (see the module doc)."""

    id: int
    name: str
    radius_mm: float | None  # > 0 trough (curves up), < 0 ridge (curves down), None flat
    direction_deg: float = 0.0
    arc_from_mm: float | None = None  # u1 (None: unbounded)
    arc_to_mm: float | None = None  # u2 (None: unbounded)

    @property
    def flat(self) -> bool:
        """Whether the former is the flat one."""
        return self.radius_mm is None

    def curvature(self, thickness_mm: float) -> float:
        """Signed curvature (1/mm) of the mid-surface of a patch of this thickness lying on the former."""
        if self.radius_mm is None:
            return 0.0
        radius = abs(self.radius_mm) - np.sign(self.radius_mm) * thickness_mm / 2
        return float(np.sign(self.radius_mm) / radius)

    @property
    def kind(self) -> str:
        """What the former bends: flat, long, short, diagonal or edge (a band from beside the centre)."""
        if self.radius_mm is None:
            return "flat"
        if self.arc_from_mm is not None or self.arc_to_mm is not None:
            return "edge"
        angle = self.direction_deg % 180
        return "long" if angle in (0, 180) else "short" if angle == 90 else "diagonal"

    def band(self) -> tuple[float, float]:
        """(u1, u2) of the arc, ±1e6 mm for unbounded ends."""
        return (
            -1e6 if self.arc_from_mm is None else float(self.arc_from_mm),
            1e6 if self.arc_to_mm is None else float(self.arc_to_mm),
        )


@dataclass(frozen=True)
class Jig:
    """The jig: its formers, the patch's pocket and the session's pace (jig.json)."""

    formers: tuple[Former, ...]
    patch_mm: tuple[float, float, float] = (65.0, 53.0, 0.6)
    pocket_clearance_mm: float = 1.0
    rim_height_mm: float = 1.5
    rim_width_mm: float = 4.0
    base_thickness_mm: float = 3.0
    tolerance: dict = field(default_factory=lambda: {"offset_mm": 1.0, "rotation_deg": 2.0})
    hold_s: float = 2.0
    presses: int = 3
    move_s: float = 4.0

    @staticmethod
    def load(path: Path | None = None) -> Jig:
        """Reads jig.json (the shipped one by default); ValueError on a malformed file."""
        path = Path(path or JIG_FILE)
        doc = json.loads(path.read_text())
        if doc.get("format") != "shapesense-jig":
            raise ValueError(f"{path} is not a jig file (format {doc.get('format')!r})")
        try:
            formers = tuple(Former(**f) for f in doc["formers"])
            keys = ("pocket_clearance_mm", "rim_height_mm", "rim_width_mm", "base_thickness_mm")
            jig = Jig(
                formers,
                tuple(doc["patch_mm"]),
                **{k: float(doc[k]) for k in keys},
                tolerance=dict(doc["tolerance"]),
                hold_s=float(doc["hold_s"]),
                presses=int(doc["presses"]),
                move_s=float(doc["move_s"]),
            )
        except (KeyError, TypeError) as exc:
            raise ValueError(f"{path}: malformed jig file: {exc}") from exc
        if len({f.id for f in formers}) != len(formers) or sum(f.flat for f in formers) != 1:
            raise ValueError(f"{path}: former ids must be unique and exactly one former flat")
        return jig

    def former(self, former_id: int) -> Former:
        """The former with this id (KeyError when there is none)."""
        for f in self.formers:
            if f.id == former_id:
                return f
        raise KeyError(f"no former {former_id} in the jig")

    @property
    def flat_former(self) -> Former:
        """The flat former (the tare)."""
        return next(f for f in self.formers if f.flat)

    def press_order(self, presses: int | None = None) -> list[Former]:
        """The guide's order: round by round, the flat former (the tare) first, then every bent one.

        Each round starts flat, so every flat press follows a bent one and is detected by the move off it."""
        bent = [f for f in self.formers if not f.flat]
        return [f for _ in range(presses or self.presses) for f in (self.flat_former, *bent)]

    def fingerprint(self) -> str:
        """A hash of the formers' geometry: a reference recording is valid only for the jig it was made on."""
        import hashlib

        geometry = [(f.id, f.radius_mm, f.direction_deg, f.arc_from_mm, f.arc_to_mm) for f in self.formers]
        return hashlib.sha256(json.dumps(geometry + [list(self.patch_mm)]).encode()).hexdigest()[:16]

    def radii_mm(self, kinds: tuple[str, ...] = (*BEND_KINDS, "edge")) -> str:
        """The radii of the formers of these kinds (every bent one by default) as a range, e.g. "R 80–140 mm"."""
        radii = [abs(f.radius_mm) for f in self.formers if f.kind in kinds]
        return f"R {min(radii):g}–{max(radii):g} mm"

    def by_kind(self, per_former: dict[int, float]) -> dict[str, float]:
        """Per-former values (former id: value) averaged over the bends (whole-width formers) and the edges."""
        groups = {"bends": BEND_KINDS, "edges": ("edge",)}
        out = {}
        for name, kinds in groups.items():
            values = [v for k, v in per_former.items() if self.former(int(k)).kind in kinds]
            if values:
                out[name] = float(np.mean(values))
        return out

    def session_s(self, presses: int | None = None) -> float:
        """How long the guided session takes: every press held, every move between presses made."""
        count = len(self.formers) * (presses or self.presses)
        return count * self.hold_s + count * self.move_s


def profile(former: Former, u: np.ndarray, thickness_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """(X, Z) of the patch's mid-surface along the former's direction at arc length u from the patch centre,
    in the frame tangent at the centre: X along n, Z up (mm)."""
    u = np.asarray(u, float)
    kappa = former.curvature(thickness_mm)
    if kappa == 0.0:
        return u.copy(), np.zeros_like(u)
    u1, u2 = former.band()
    inside = np.clip(u, u1, u2)
    start = float(np.clip(0.0, u1, u2))
    theta = kappa * (inside - start)  # tangent angle, 0 at the centre
    x = np.sin(theta) / kappa + (u - inside) * np.cos(theta) + start
    z = (1 - np.cos(theta)) / kappa + (u - inside) * np.sin(theta)
    return x, z


def pressed_points(former: Former, thickness_mm: float = 0.6) -> np.ndarray:
    """The 20 feature points (mm, relative to point 11) of a patch pressed flat onto the former: (20, 3)."""
    flat = point_grid.flat_points()  # relative to point 11; the patch centre is (0, −6) from it
    centre = flat[point_grid.index(2, 0)] + (flat[point_grid.index(2, 3)] - flat[point_grid.index(2, 0)]) / 2
    st = flat[:, :2] - centre[:2]  # material coordinates from the patch centre
    phi = np.deg2rad(former.direction_deg)
    n, m = np.array([np.cos(phi), np.sin(phi)]), np.array([-np.sin(phi), np.cos(phi)])
    x, z = profile(former, st @ n, thickness_mm)
    points = np.concatenate([x[:, None] * n + (st @ m)[:, None] * m, z[:, None]], axis=1)
    return points - points[point_grid.ORIGIN]


def surface_height(former: Former, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Height (mm) of the former's top surface at (x, y) in the pocket's frame (origin: where the patch
    centre sits, z = 0 there), over the whole former: the arc of radius |R| itself, not the patch's."""
    x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
    if former.flat:
        return np.zeros_like(x)
    phi = np.deg2rad(former.direction_deg)
    u = x * np.cos(phi) + y * np.sin(phi)  # horizontal distance along n
    radius = float(former.radius_mm)
    r = abs(radius)
    u1, u2 = former.band()
    start = float(np.clip(0.0, u1, u2))
    # the arc in horizontal coordinates: centre of curvature above (trough) or below (ridge) the band start
    x1 = start + r * np.sin(np.clip((u1 - start) / r, -np.pi / 2, 0)) if u1 > -1e5 else -np.inf
    x2 = start + r * np.sin(np.clip((u2 - start) / r, 0, np.pi / 2)) if u2 < 1e5 else np.inf
    inside = np.clip(u, max(x1, start - 0.999 * r), min(x2, start + 0.999 * r))
    z = np.sign(radius) * (r - np.sqrt(r**2 - (inside - start) ** 2))
    slope = np.sign(radius) * (inside - start) / np.sqrt(r**2 - (inside - start) ** 2)
    return z + (u - inside) * slope  # straight (tangent) beyond the band
