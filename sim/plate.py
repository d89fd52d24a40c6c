"""Plate physics of the twin: deformation families, near-inextensible feature points, surface curvature.

A deformation is a smooth deflection field w(s, t) over the plate's material coordinates (s along the
65 mm side, t along the 53 mm side, origin at the plate centre). Feature points follow a near-inextensible
mapping: arc length along both material directions is kept, so the in-plane coordinates pull in as the
plate bends (see sim/README.md for the formulas). All lengths are in mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PLATE_LENGTH_MM = 65.0  # s extent
PLATE_WIDTH_MM = 53.0  # t extent
PLATE_THICKNESS_MM = 0.6
GRID_COLUMNS = 5  # along s
GRID_ROWS = 4  # along t
GRID_SPACING_MM = 12.0
ORIGIN_POINT = 11  # 1-based number of the point all coordinates are relative to

FAMILIES = ("bend_long", "bend_short", "corner", "multi_corner", "diagonal", "twist", "fold", "combined")
LEVELS = 5  # graded bending levels, as on the paper's bending platform
MIN_RADIUS_MM = 45.0  # the tightest bend (level 5): strain 0.67 % on the bottom face


def feature_points_flat() -> np.ndarray:
    """Material (s, t) of the 20 feature points, numbered column by column, 4 per column: (20, 2)."""
    s = (np.arange(GRID_COLUMNS) - (GRID_COLUMNS - 1) / 2) * GRID_SPACING_MM
    t = (np.arange(GRID_ROWS) - (GRID_ROWS - 1) / 2) * GRID_SPACING_MM
    # point k (0-based) is column k // 4, row k % 4: point 11 is column 2 (centre), row 2 (just off centre)
    return np.array([[s[k // GRID_ROWS], t[k % GRID_ROWS]] for k in range(GRID_COLUMNS * GRID_ROWS)])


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


_HALF_LENGTH = 32.5  # mm: the curvature gradient g of a bend is relative to this distance


def _term(kind: str, a: float, params: tuple[float, ...], s: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
    """One deflection term and its derivatives; `a` is a curvature in 1/mm."""
    z = np.zeros(np.broadcast(s, t).shape)
    if kind == "bend":  # bend about an axis at angle phi, curvature a (1 + g u / L): w = a (u²/2 + g u³ / 6L)
        phi, g = params if len(params) == 2 else (params[0], 0.0)
        c, d = np.cos(phi), np.sin(phi)
        u = c * s + d * t
        w = a * (0.5 * u**2 + g * u**3 / (6 * _HALF_LENGTH))
        wu = a * (u + g * u**2 / (2 * _HALF_LENGTH))
        wuu = a * (1 + g * u / _HALF_LENGTH)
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
    if kind == "twist":  # w = a s t
        return (a * s * t, a * t + z, a * s + z, z, z + a, z)
    raise ValueError(f"unknown deflection term {kind!r}")


def random_deformation(rng: np.random.Generator, family: str | None = None, level: int | None = None) -> Deformation:
    """Draws a deformation of a family (random when None) at a bending level 1..LEVELS."""
    family = family or FAMILIES[rng.integers(len(FAMILIES))]
    level = level or int(rng.integers(1, LEVELS + 1))
    kappa_max = 1.0 / MIN_RADIUS_MM * level / LEVELS
    sign = rng.choice([-1.0, 1.0])
    jitter = rng.uniform(0.75, 1.0)
    k = sign * kappa_max * jitter
    half_s, half_t = PLATE_LENGTH_MM / 2, PLATE_WIDTH_MM / 2
    g = rng.uniform(-0.6, 0.6)  # hand bends are not uniform: curvature changes along the bend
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
        terms = [(kind, 0.6 * a, p) for part in parts for kind, a, p in part.terms]
    else:
        raise ValueError(f"unknown family {family!r}")
    return Deformation(family, level, tuple((kind, float(a), tuple(float(x) for x in p)) for kind, a, p in terms))


FLAT = Deformation("flat", 0, ())


def surface_points(deformation: Deformation, st: np.ndarray, samples: int = 64) -> np.ndarray:
    """3-D positions (mm, plate-centre frame) of material points st (N, 2) under a deformation: (N, 3).

    Near-inextensible: x = ∫0^s sqrt(1 - w_s²) ds' along t = const, y = ∫0^t sqrt(1 - w_t²) dt' along
    s = const, z = w(s, t), integrated numerically with `samples` steps.
    """
    s, t = st[:, 0:1], st[:, 1:2]
    frac = np.linspace(0.0, 1.0, samples)[None, :]  # (1, samples)
    _, ws, _, _, _, _ = deformation.deflection(s * frac, np.broadcast_to(t, (len(st), samples)))
    _, _, wt, _, _, _ = deformation.deflection(np.broadcast_to(s, (len(st), samples)), t * frac)
    x = s[:, 0] * np.trapezoid(np.sqrt(np.clip(1 - ws**2, 0.0, 1.0)), frac[0], axis=1)
    y = t[:, 0] * np.trapezoid(np.sqrt(np.clip(1 - wt**2, 0.0, 1.0)), frac[0], axis=1)
    z = deformation.deflection(st[:, 0], st[:, 1])[0]
    return np.stack([x, y, z], axis=1)


def surface_grid(deformation: Deformation, s_axis: np.ndarray, t_axis: np.ndarray) -> np.ndarray:
    """surface_points on a grid, integrated cumulatively along its lines: (len(t_axis), len(s_axis), 3).

    Both axes must be evenly spaced and contain 0 (the integrals start there).
    """
    ss, tt = np.meshgrid(s_axis, t_axis)
    w, ws, wt, _, _, _ = deformation.deflection(ss, tt)
    i0, j0 = int(np.argmin(np.abs(s_axis))), int(np.argmin(np.abs(t_axis)))
    if abs(s_axis[i0]) > 1e-9 or abs(t_axis[j0]) > 1e-9:
        raise ValueError("grid axes must contain 0")
    fx = np.sqrt(np.clip(1 - ws**2, 0.0, 1.0))
    fy = np.sqrt(np.clip(1 - wt**2, 0.0, 1.0))
    x = _cumulative_from(fx, s_axis, i0, axis=1)
    y = _cumulative_from(fy, t_axis, j0, axis=0)
    return np.stack([x, y, w], axis=-1)


def _cumulative_from(f: np.ndarray, axis_values: np.ndarray, origin: int, axis: int) -> np.ndarray:
    """Trapezoid integral of f along an axis, from the grid index `origin` (signed)."""
    step = axis_values[1] - axis_values[0]
    f = np.moveaxis(f, axis, 0)
    inc = 0.5 * (f[1:] + f[:-1]) * step
    total = np.concatenate([np.zeros_like(f[:1]), np.cumsum(inc, axis=0)], axis=0)
    return np.moveaxis(total - total[origin], 0, axis)


def feature_points(deformation: Deformation) -> np.ndarray:
    """The 20 feature points relative to point 11, in mm: (20, 3)."""
    points = surface_points(deformation, feature_points_flat())
    return points - points[ORIGIN_POINT - 1]


def normal_curvature(deformation: Deformation, s: np.ndarray, t: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Curvature (1/mm) along direction `angle` (rad from the s axis); positive when concave up."""
    _, _, _, wss, wst, wtt = deformation.deflection(s, t)
    c, d = np.cos(angle), np.sin(angle)
    return wss * c * c + 2 * wst * c * d + wtt * d * d
