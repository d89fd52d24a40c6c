"""Plate physics of the twin: deformation families, near-inextensible feature points, surface curvature.

A deformation is a smooth deflection field w(s, t) over the plate's material coordinates (s along the
65 mm side, t along the 53 mm side, origin at the plate centre), a sum of terms. Feature points follow a
near-inextensible mapping: each bend or lift pulls the plate in along its direction so that it keeps its
length exactly; twist keeps the lengths of both grid line families. Where terms combine into a doubly curved
surface the mid-surface stretches, and `membrane_strain` is that stretch (see sim/README.md for the
formulas). All lengths are in mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapesense.host import point_grid

PLATE_LENGTH_MM = 65.0  # s extent
PLATE_WIDTH_MM = 53.0  # t extent
PLATE_THICKNESS_MM = 0.6
GRID_COLUMNS = point_grid.COLUMNS  # along s (the numbering: host/point_grid.py)
GRID_ROWS = point_grid.ROWS  # along t
GRID_SPACING_MM = point_grid.SPACING_MM
ORIGIN_POINT = point_grid.ORIGIN + 1  # 1-based number of the point all coordinates are relative to

FAMILIES = ("bend_long", "bend_short", "corner", "multi_corner", "diagonal", "twist", "fold", "combined")
LEVELS = 5  # graded bending levels, as on the paper's bending platform
MIN_RADIUS_MM = 45.0  # the tightest bend (level 5): strain 0.67 % on the bottom face
LEVEL_SPREAD = (0.75, 1.0)  # a level's bends reach this fraction of its curvature (a hand's spread)
BEND_GRADIENT = 0.6  # a bend's curvature gradient g is drawn in ±this
COMBINED_SCALE = 0.6  # a combined shape: this much of each of two other families' terms


def feature_points_flat() -> np.ndarray:
    """Material (s, t) of the 20 feature points, numbered column by column, 4 per column: (20, 2)."""
    s = (np.arange(GRID_COLUMNS) - (GRID_COLUMNS - 1) / 2) * GRID_SPACING_MM
    t = (np.arange(GRID_ROWS) - (GRID_ROWS - 1) / 2) * GRID_SPACING_MM
    # point k (0-based) is column k // 4, row k % 4: point 11 is column 2 (centre), row 2 (just off centre)
    return np.array([[s[k // GRID_ROWS], t[k % GRID_ROWS]] for k in range(point_grid.POINTS)])


@dataclass(frozen=True)
class Deformation:
    """A deflection field w(s, t) = sum of terms; each term is (kind, amplitude, extra parameters)."""

    family: str
    level: int
    terms: tuple[tuple[str, float, tuple[float, ...]], ...]

    def deflection(self, s: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """w and its derivatives w_s, w_t, w_ss, w_st, w_tt at the given material coordinates."""
        out = [np.zeros(np.broadcast(s, t).shape) for _ in range(6)]
        for kind, a, params in self.terms:
            for acc, part in zip(out, _term(kind, a, params, s, t), strict=True):
                acc += part
        return tuple(out)


BEND_GRADIENT_LENGTH_MM = 32.5  # the curvature gradient g of a bend is relative to this distance


def _term(kind: str, a: float, params: tuple[float, ...], s: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
    """One deflection term and its derivatives; `a` is a curvature in 1/mm."""
    z = np.zeros(np.broadcast(s, t).shape)
    if kind == "bend":  # bend about an axis at angle phi, curvature a (1 + g u / L): w = a (u²/2 + g u³ / 6L)
        phi, g = params if len(params) == 2 else (params[0], 0.0)
        c, d = np.cos(phi), np.sin(phi)
        u = c * s + d * t
        w = a * (0.5 * u**2 + g * u**3 / (6 * BEND_GRADIENT_LENGTH_MM))
        wu = a * (u + g * u**2 / (2 * BEND_GRADIENT_LENGTH_MM))
        wuu = a * (1 + g * u / BEND_GRADIENT_LENGTH_MM)
        return (w, wu * c, wu * d, wuu * c * c, wuu * c * d, wuu * d * d)
    if kind == "lift":  # a corner lifted beyond a fold line: w = a/2 softplus(n.p - d0)^2, smooth fold
        phi, d0, width = params
        c, d = np.cos(phi), np.sin(phi)
        u = (c * s + d * t - d0) / width
        sp = width * np.logaddexp(0.0, u)  # softplus, in mm
        sig = 1.0 / (1.0 + np.exp(-u))
        dsig = sig * (1 - sig) / width
        w = 0.5 * a * sp**2
        first = a * sp * sig  # dw/du_mm
        second = a * (sig**2 + sp * dsig)
        return (w, first * c, first * d, second * c * c, second * c * d, second * d * d)
    if kind == "arc":  # a circular arc of curvature a on u1 < u < u2, straight beyond: a patch pressed on a former
        phi, u1, u2 = params
        c, d = np.cos(phi), np.sin(phi)
        u = c * s + d * t
        if a == 0.0:
            return (z, z, z, z, z, z)
        inside = np.clip(u, u1, u2)
        theta = a * (inside - np.clip(0.0, u1, u2))  # tangent angle, 0 at the plate centre
        w = (1 - np.cos(theta)) / a + (u - inside) * np.sin(theta)  # exactly the arc: slope sin θ, so |p'| = 1
        wu = np.sin(theta)
        wuu = np.where((u > u1) & (u < u2), a * np.cos(theta), 0.0)
        return (w, wu * c, wu * d, wuu * c * c, wuu * c * d, wuu * d * d)
    if kind == "twist":  # w = a s t
        return (a * s * t, a * t + z, a * s + z, z, z + a, z)
    raise ValueError(f"unknown deflection term {kind!r}")


def level_radii_mm(level: int) -> tuple[float, float]:
    """The tightest radius (mm) a random deformation of this level bends to: (smallest, largest)."""
    return MIN_RADIUS_MM * LEVELS / level, MIN_RADIUS_MM * LEVELS / (level * LEVEL_SPREAD[0])


def random_deformation(rng: np.random.Generator, family: str | None = None, level: int | None = None) -> Deformation:
    """Draws a deformation of a family (random when None) at a bending level 1..LEVELS."""
    family = family or FAMILIES[rng.integers(len(FAMILIES))]
    level = level or int(rng.integers(1, LEVELS + 1))
    kappa_max = 1.0 / MIN_RADIUS_MM * level / LEVELS
    sign = rng.choice([-1.0, 1.0])
    jitter = rng.uniform(*LEVEL_SPREAD)
    k = sign * kappa_max * jitter
    half_s, half_t = PLATE_LENGTH_MM / 2, PLATE_WIDTH_MM / 2
    g = rng.uniform(-BEND_GRADIENT, BEND_GRADIENT)  # hand bends are not uniform: curvature changes along the bend
    kb = k / (1 + abs(g))  # keeps the tightest radius at MIN_RADIUS_MM
    if family == "bend_long":
        terms = [("bend", kb, (rng.normal(0, 0.08), g))]
    elif family == "bend_short":
        terms = [("bend", kb, (np.pi / 2 + rng.normal(0, 0.08), g))]
    elif family == "diagonal":
        terms = [("bend", kb, (rng.choice([np.pi / 4, -np.pi / 4]) + rng.normal(0, 0.1), g))]
    elif family == "fold":  # a crease band anywhere across the plate, one side lifted
        terms = [
            ("lift", k * rng.uniform(0.7, 1.0), (rng.uniform(0, 2 * np.pi), rng.uniform(-15, 15), rng.uniform(2, 8)))
        ]
    elif family == "twist":
        terms = [("twist", 0.6 * k, ())]
    elif family in ("corner", "multi_corner"):
        count = 1 if family == "corner" else int(rng.integers(2, 5))
        corners = rng.permutation(4)[:count]
        terms = []
        for corner in corners:
            cs, ct = (1 if corner & 1 else -1), (1 if corner & 2 else -1)
            phi = np.arctan2(ct * half_t, cs * half_s) + rng.normal(0, 0.15)
            reach = np.hypot(half_s, half_t)
            d0 = reach * rng.uniform(0.35, 0.6)
            terms.append(("lift", 2.0 * k * rng.uniform(0.7, 1.0), (phi, d0, rng.uniform(2, 8))))
    elif family == "combined":
        parts = [random_deformation(rng, f, level) for f in rng.choice(FAMILIES[:-1], size=2, replace=False)]
        terms = [(kind, COMBINED_SCALE * a, p) for part in parts for kind, a, p in part.terms]
    else:
        raise ValueError(f"unknown family {family!r}")
    return Deformation(family, level, tuple((kind, float(a), tuple(float(x) for x in p)) for kind, a, p in terms))


FLAT = Deformation("flat", 0, ())


class FieldCache:
    """One deformation's deflection fields at evaluation points it has seen (small point sets only).

    A smooth motion re-evaluates the same gauge and feature-point quadratures every frame; the fields are linear
    in the terms' amplitudes, so a blend of two cached ends costs one weighted sum instead of every term again.
    """

    MAX_POINTS = 50_000  # larger sets (the renderer's mesh) are evaluated directly

    def __init__(self, deformation: Deformation):
        self.deformation = deformation
        self._fields: dict[tuple, tuple[np.ndarray, ...]] = {}

    def deflection(self, s: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """deformation.deflection(s, t), remembered for these exact points."""
        s, t = np.broadcast_arrays(np.asarray(s, float), np.asarray(t, float))
        if s.size > self.MAX_POINTS:
            return self.deformation.deflection(s, t)
        key = (s.shape, s.tobytes(), t.tobytes())
        if key not in self._fields:
            self._fields[key] = self.deformation.deflection(s, t)
        return self._fields[key]


@dataclass(frozen=True)
class Blend(Deformation):
    """(1 − weight)·first + weight·second, with `terms` holding both ends' terms scaled (so it is a Deformation)."""

    weight: float = 0.0
    ends: tuple[FieldCache, FieldCache] | None = None

    @classmethod
    def of(cls, first: FieldCache, second: FieldCache, weight: float) -> Blend:
        """The blend of two cached deformations; family and level are the second's."""
        terms = tuple((k, (1 - weight) * a, q) for k, a, q in first.deformation.terms)
        terms += tuple((k, weight * a, q) for k, a, q in second.deformation.terms)
        d = second.deformation
        return cls(d.family, d.level, terms, weight=float(weight), ends=(first, second))

    def deflection(self, s: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """The weighted sum of the two ends' fields (equal to summing the scaled terms, to rounding)."""
        first, second = (end.deflection(s, t) for end in self.ends)
        return tuple((1 - self.weight) * f + self.weight * g for f, g in zip(first, second, strict=True))


MAPPING_STEP_MM = 0.05  # the pull-in of one bend or lift is tabulated at this step and interpolated
_U_TABLE = np.linspace(-50.0, 50.0, round(100.0 / MAPPING_STEP_MM) + 1)  # mm along a term (the plate's ±42 mm)


def _direction(kind: str, params: tuple[float, ...]) -> np.ndarray | None:
    """The in-plane unit direction a developable term varies along (None for twist)."""
    return None if kind == "twist" else np.array([np.cos(params[0]), np.sin(params[0])])


def _displacement(kind: str, a: float, params: tuple[float, ...], s: np.ndarray, t: np.ndarray, slope: np.ndarray):
    """In-plane displacement (dx, dy) of one bend or lift and its gradient (..., 2, 2) (rows dx, dy; columns ∂s, ∂t).

    The term w = f(u), u = n·p, is developable and mapped exactly isometrically: the plate pulls in along n
    by Δ(u) = ∫0^u (sqrt(1 − f'²) − 1) du', tabulated at 0.05 mm. `slope` is f' at the points.
    """
    n = _direction(kind, params)
    slope_table = _slope_along(kind, a, params, n, _U_TABLE)
    shrink = np.sqrt(np.clip(1 - slope_table**2, 0.0, 1.0)) - 1
    pull = np.concatenate([[0.0], np.cumsum(0.5 * (shrink[1:] + shrink[:-1]) * np.diff(_U_TABLE))])
    pull -= pull[len(_U_TABLE) // 2]  # Δ(0) = 0
    u = n[0] * s + n[1] * t
    du = np.interp(u, _U_TABLE, pull)
    shrink_here = np.sqrt(np.clip(1 - slope**2, 0.0, 1.0)) - 1
    grad = shrink_here[..., None, None] * np.outer(n, n)
    return du * n[0], du * n[1], grad


def _slope_along(kind: str, a: float, params: tuple[float, ...], n: np.ndarray, u: np.ndarray) -> np.ndarray:
    """f'(u) of a developable term: its slope along its direction n at distance u."""
    _, ws, wt, _, _, _ = _term(kind, a, params, u * n[0], u * n[1])
    return ws * n[0] + wt * n[1]


def _mapping(deformation: Deformation, s: np.ndarray, t: np.ndarray):
    """3-D positions (..., 3), the in-plane displacement gradient (..., 2, 2) and the deflection fields at (s, t).

    One bend or lift: mapped exactly isometrically (_displacement). Twist and sums of terms (doubly curved):
    both grid line families keep their length (_grid_line_mapping), so the stretch goes into shear.
    """
    s, t = np.broadcast_arrays(np.asarray(s, float), np.asarray(t, float))
    fields = deformation.deflection(s, t)
    z, ws, wt = fields[:3]
    if len(deformation.terms) == 1 and _direction(deformation.terms[0][0], deformation.terms[0][2]) is not None:
        kind, a, params = deformation.terms[0]
        n = _direction(kind, params)
        dx, dy, grad = _displacement(kind, a, params, s, t, ws * n[0] + wt * n[1])
        return np.stack([s + dx, t + dy, z], axis=-1), grad, fields
    if not deformation.terms:
        return np.stack([s, t, z], axis=-1), np.zeros(s.shape + (2, 2)), fields
    return (*_grid_line_mapping(deformation, s, t, fields), fields)


_QUADRATURE = np.linspace(0.0, 1.0, 64)


def _grid_line_mapping(deformation: Deformation, s: np.ndarray, t: np.ndarray, fields: tuple[np.ndarray, ...]):
    """x = ∫0^s sqrt(1 − w_s²) ds' along t = const, y = ∫0^t sqrt(1 − w_t²) dt' along s = const; and their gradient.

    `fields` is the deformation's deflection at (s, t).
    """
    f = _QUADRATURE
    _, ws, _, _, wst_s, _ = deformation.deflection(s[..., None] * f, t[..., None] + 0 * f)  # along s, t fixed
    _, _, wt, _, wst_t, _ = deformation.deflection(s[..., None] + 0 * f, t[..., None] * f)  # along t, s fixed
    root_s, root_t = np.sqrt(np.clip(1 - ws**2, 1e-6, 1)), np.sqrt(np.clip(1 - wt**2, 1e-6, 1))
    x = s * np.trapezoid(root_s, f, axis=-1)
    y = t * np.trapezoid(root_t, f, axis=-1)
    z, ws_here, wt_here = fields[:3]
    dx_dt = -s * np.trapezoid(ws * wst_s / root_s, f, axis=-1)
    dy_ds = -t * np.trapezoid(wt * wst_t / root_t, f, axis=-1)
    grad = np.stack(
        [
            np.stack([np.sqrt(np.clip(1 - ws_here**2, 0, 1)) - 1, dx_dt], -1),
            np.stack([dy_ds, np.sqrt(np.clip(1 - wt_here**2, 0, 1)) - 1], -1),
        ],
        -2,
    )
    return np.stack([x, y, z], axis=-1), grad


def surface_points(deformation: Deformation, st: np.ndarray) -> np.ndarray:
    """3-D positions (mm, plate-centre frame) of material points st (N, 2) under a deformation: (N, 3).

    z = w(s, t); the in-plane coordinates pull in so that lengths are kept (exactly for one bend or lift;
    see _mapping and sim/README.md).
    """
    return _mapping(deformation, st[:, 0], st[:, 1])[0]


def surface_grid(deformation: Deformation, s_axis: np.ndarray, t_axis: np.ndarray) -> np.ndarray:
    """surface_points on the grid s_axis × t_axis: (len(t_axis), len(s_axis), 3).

    Where _mapping integrates along grid lines (twist, sums of terms) and both axes hold 0 on evenly
    spaced steps, the grid's own lines are the integration paths: cumulative trapezoids from s = 0 and
    t = 0 over the grid's fields, one deflection evaluation per node instead of 128. With the renderer's
    0.5 mm mesh this matches the 64-point quadrature of surface_points within 1e-3 mm (typically 1e-4 mm;
    both are quadratures of the same integral, tests compare).
    """
    ss, tt = np.meshgrid(s_axis, t_axis)
    single = len(deformation.terms) == 1 and _direction(deformation.terms[0][0], deformation.terms[0][2]) is not None
    if single or not deformation.terms or not (_even_through_zero(s_axis) and _even_through_zero(t_axis)):
        return _mapping(deformation, ss, tt)[0]
    z, ws, wt = deformation.deflection(ss, tt)[:3]  # (Nt, Ns) each
    x = _integral_from_zero(np.sqrt(np.clip(1 - ws**2, 1e-6, 1)), s_axis, axis=1)  # along s, t fixed
    y = _integral_from_zero(np.sqrt(np.clip(1 - wt**2, 1e-6, 1)), t_axis, axis=0)  # along t, s fixed
    return np.stack([x, y, z], axis=-1)


def _even_through_zero(axis: np.ndarray) -> bool:
    """Whether a grid axis is evenly spaced, increasing, and has a node at 0."""
    steps = np.diff(axis)
    return len(axis) > 1 and bool(np.all(steps > 0)) and np.allclose(steps, steps[0]) and bool(np.any(axis == 0))


def _integral_from_zero(values: np.ndarray, axis_values: np.ndarray, axis: int) -> np.ndarray:
    """∫ from the node at 0 to each node of `values` along one grid axis (trapezoids): the same shape."""
    step = axis_values[1] - axis_values[0]
    values = np.moveaxis(values, axis, 0)
    running = np.concatenate([np.zeros_like(values[:1]), np.cumsum(0.5 * (values[1:] + values[:-1]) * step, axis=0)])
    running -= running[int(np.flatnonzero(axis_values == 0)[0])]
    return np.moveaxis(running, 0, axis)


def membrane_strain(deformation: Deformation, s: np.ndarray, t: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Mid-surface stretch along direction `angle` (rad from the s axis) at material points: |J·d| − 1.

    Zero for a single bend or lift (developable); twist and combinations of bends at different angles have
    Gaussian curvature, so the mid-surface must stretch somewhere, and a gauge there reads it.
    """
    _, grad, (_, ws, wt, _, _, _) = _mapping(deformation, s, t)
    c, d = np.cos(angle), np.sin(angle)
    jx = c + grad[..., 0, 0] * c + grad[..., 0, 1] * d
    jy = d + grad[..., 1, 0] * c + grad[..., 1, 1] * d
    return np.sqrt(jx**2 + jy**2 + (ws * c + wt * d) ** 2) - 1


def feature_points(deformation: Deformation) -> np.ndarray:
    """The 20 feature points relative to point 11, in mm: (20, 3)."""
    points = surface_points(deformation, feature_points_flat())
    return points - points[ORIGIN_POINT - 1]


def normal_curvature(deformation: Deformation, s: np.ndarray, t: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Curvature (1/mm) along direction `angle` (rad from the s axis); positive when concave up."""
    _, _, _, wss, wst, wtt = deformation.deflection(s, t)
    c, d = np.cos(angle), np.sin(angle)
    return wss * c * c + 2 * wst * c * d + wtt * d * d
