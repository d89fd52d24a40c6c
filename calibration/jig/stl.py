"""Printable STL files of the jig's formers (`shapesense jig stl --out DIR`), written with numpy-stl.

Each former is one closed solid: a block whose top is the former's surface (calibration/jig/formers.py) inside a
recess the size of the patch plus `pocket_clearance_mm` on every side, a rim `rim_height_mm` above the
surface around it (the patch sits in the recess: its offset is within the clearance, its rotation within
what the clearance allows), and a flat bottom `base_thickness_mm` below the surface's lowest point. The top
is a height field on a grid that has lines on the recess's edges (the rim's walls are vertical to 0.01 mm).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from shapesense.calibration.jig.formers import Former, Jig, surface_height

GRID_MM = 0.5  # spacing of the top surface's grid
WALL_MM = 0.01  # horizontal run of the rim's walls


def recess_half_size(jig: Jig) -> tuple[float, float]:
    """Half the recess's length and width (mm)."""
    return jig.patch_mm[0] / 2 + jig.pocket_clearance_mm, jig.patch_mm[1] / 2 + jig.pocket_clearance_mm


def _axis(half_recess: float, half_outer: float) -> np.ndarray:
    steps = int(np.ceil(2 * half_outer / GRID_MM))
    edges = [-half_recess - WALL_MM, -half_recess, half_recess, half_recess + WALL_MM]
    return np.unique(np.concatenate([np.linspace(-half_outer, half_outer, steps + 1), edges]))


def top_surface(former: Former, jig: Jig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The solid's top as a height field: x (Nx,), y (Ny,), z (Ny, Nx) mm, the recess floor at the centre z = 0."""
    hx, hy = recess_half_size(jig)
    x = _axis(hx, hx + jig.rim_width_mm)
    y = _axis(hy, hy + jig.rim_width_mm)
    xx, yy = np.meshgrid(x, y)
    z = surface_height(former, xx, yy)
    rim = (np.abs(xx) > hx + WALL_MM / 2) | (np.abs(yy) > hy + WALL_MM / 2)
    return x, y, z + np.where(rim, jig.rim_height_mm, 0.0)


def former_mesh(former: Former, jig: Jig):
    """The former's closed solid as a numpy-stl Mesh (outward normals)."""
    from stl import mesh

    x, y, z = top_surface(former, jig)
    bottom = float(z.min()) - jig.base_thickness_mm
    xx, yy = np.meshgrid(x, y)
    top = np.stack([xx, yy, z], axis=-1)  # (Ny, Nx, 3)
    floor = np.stack([xx, yy, np.full_like(z, bottom)], axis=-1)
    triangles = [*_grid_triangles(top, up=True), *_grid_triangles(floor, up=False)]
    for edge_top, edge_floor in _boundary(top, floor):
        wall = np.stack([edge_top, edge_floor])  # (2, M, 3): a strip from the top edge down to the floor
        triangles.extend(_grid_triangles(wall, up=True))
    faces = np.concatenate(triangles)
    solid = mesh.Mesh(np.zeros(len(faces), dtype=mesh.Mesh.dtype))
    solid.vectors[:] = faces
    solid.update_normals()
    return solid


def _grid_triangles(grid: np.ndarray, up: bool) -> list[np.ndarray]:
    """Two triangles per cell of a (R, C, 3) grid of vertices, wound counter-clockwise seen from +z when up."""
    a, b = grid[:-1, :-1], grid[:-1, 1:]
    c, d = grid[1:, :-1], grid[1:, 1:]
    first, second = np.stack([a, b, d], axis=-2), np.stack([a, d, c], axis=-2)
    tris = [first.reshape(-1, 3, 3), second.reshape(-1, 3, 3)]
    return tris if up else [t[:, ::-1] for t in tris]


def _boundary(top: np.ndarray, floor: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The four side edges, each walked so that its wall strip faces outwards."""
    return [
        (top[0, ::-1], floor[0, ::-1]),  # y min, walked towards −x
        (top[-1], floor[-1]),  # y max, towards +x
        (top[:, 0], floor[:, 0]),  # x min, towards +y
        (top[::-1, -1], floor[::-1, -1]),  # x max, towards −y
    ]


def file_name(former: Former) -> str:
    """former-02-long-trough-r60.stl"""
    slug = re.sub(r"[^a-z0-9]+", "-", former.name.lower()).strip("-")
    return f"former-{former.id:02d}-{slug}.stl"


def write_stl(jig: Jig, out: Path) -> list[Path]:
    """Writes one binary STL per former into out/; returns the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for former in jig.formers:
        path = out / file_name(former)
        former_mesh(former, jig).save(str(path))
        paths.append(path)
    return paths
