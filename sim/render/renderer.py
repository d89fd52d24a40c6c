"""Renders a checkerboard on a (deformed) surface as a camera of the twin's stereo rig sees it.

Method: the board's surface is sampled on a 0.5 mm mesh of material coordinates (s, t) and projected to the
camera's undistorted normalised coordinates. Every pixel's ray is inverted back to (s, t) by Newton steps on
that mesh (start: the homography of the mesh), so the checker texture is evaluated exactly per pixel and
anti-aliased by its footprint. Lambert shading from the surface normal, a lighting gradient, lens blur and
sensor noise follow. Assumes no self-occlusion (true for the patch's bends seen from the front).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from shapesense.sim.physics import plate
from shapesense.sim.render.stereo_rig import Camera, Pose, StereoRig

MESH_STEP_MM = 0.5
BLUR_PX = (0.5, 1.2)  # a view's Gaussian lens blur, sigma drawn in this range
NOISE_GREY = (1.0, 3.5)  # its sensor noise, sigma in grey levels
NEWTON_STEPS = 4


@dataclass(frozen=True)
class Board:
    """A checkerboard: inner corners (along s, along t), square size, first inner corner and half extents."""

    corners: tuple[int, int]
    square_mm: float
    first_corner: tuple[float, float]
    half_extent: tuple[float, float]

    def corner_positions(self) -> np.ndarray:
        """Material (s, t) of the inner corners, row by row along s as OpenCV lists them: (N, 2)."""
        cols, rows = self.corners
        s = self.first_corner[0] + self.square_mm * np.arange(cols)
        t = self.first_corner[1] + self.square_mm * np.arange(rows)
        return np.array([[si, ti] for ti in t for si in s])


# The patch: its 20 feature points are the inner corners; the outer squares are cut by the plate's edge.
PATCH_BOARD = Board(
    (plate.GRID_COLUMNS, plate.GRID_ROWS),
    plate.GRID_SPACING_MM,
    (-(plate.GRID_COLUMNS - 1) / 2 * plate.GRID_SPACING_MM, -(plate.GRID_ROWS - 1) / 2 * plate.GRID_SPACING_MM),
    (plate.PLATE_LENGTH_MM / 2, plate.PLATE_WIDTH_MM / 2),
)
# A printed calibration board: 9 × 6 inner corners of 10 mm with a white margin.
CALIBRATION_BOARD = Board((9, 6), 10.0, (-40.0, -25.0), (60.0, 45.0))


@dataclass(frozen=True)
class Look:
    """Lighting and image degradation of one shot."""

    gain: float = 1.0
    light_dir: tuple[float, float, float] = (0.2, -0.3, 1.0)  # towards the light, board frame
    gradient: tuple[float, float] = (0.0, 0.0)  # relative brightness change across the image (x, y)
    blur_px: float = 0.7  # Gaussian sigma
    noise: float = 2.0  # sensor noise sigma in grey levels

    @staticmethod
    def random(rng: np.random.Generator) -> Look:
        """Varied lighting within what a lit bench sees."""
        light = (rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 1.0)
        return Look(
            rng.uniform(0.75, 1.15),
            light,
            tuple(rng.uniform(-0.25, 0.25, 2)),
            rng.uniform(*BLUR_PX),
            rng.uniform(*NOISE_GREY),
        )


class Surface:
    """A board's shape: board-frame positions of material points, at points and on grids."""

    def points(self, st: np.ndarray) -> np.ndarray:
        """Positions (N, 3) of material points st (N, 2); this base is a rigid flat board."""
        return np.concatenate([st, np.zeros((len(st), 1))], axis=1)

    def grid(self, s_axis: np.ndarray, t_axis: np.ndarray) -> np.ndarray:
        """Positions on the grid s_axis × t_axis: (len(t_axis), len(s_axis), 3)."""
        ss, tt = np.meshgrid(s_axis, t_axis)
        return self.points(np.stack([ss.ravel(), tt.ravel()], axis=1)).reshape(*ss.shape, 3)


class PatchSurface(Surface):
    """The patch's surface under a deformation (plate-centre frame)."""

    def __init__(self, deformation: plate.Deformation):
        self.deformation = deformation

    def points(self, st: np.ndarray) -> np.ndarray:
        """Near-inextensible positions of material points (plate.surface_points)."""
        return plate.surface_points(self.deformation, st)

    def grid(self, s_axis: np.ndarray, t_axis: np.ndarray) -> np.ndarray:
        """The same surface integrated along the grid lines (plate.surface_grid)."""
        return plate.surface_grid(self.deformation, s_axis, t_axis)


flat_surface = Surface()


def patch_surface(deformation: plate.Deformation) -> PatchSurface:
    """The patch's surface under a deformation."""
    return PatchSurface(deformation)


def _background(size: tuple[int, int], seed: int) -> np.ndarray:
    """A light, slightly textured bench surface, (h, w) in [0, 1]."""
    w, h = size
    rng = np.random.default_rng(seed)
    coarse = rng.normal(0, 1, (h // 40 + 2, w // 40 + 2)).astype(np.float32)
    smooth = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    return 0.62 + 0.03 * smooth


def _soft_sign(u: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """±1 by square parity along one axis (u in squares), blended to 0 over a line within the footprint."""
    parity = 1.0 - 2.0 * (np.floor(u) % 2)
    edge = np.abs(u - np.round(u))
    return parity * np.clip(edge / np.maximum(0.5 * footprint, 1e-6), 0.0, 1.0)


def _checker(board: Board, s: np.ndarray, t: np.ndarray, ws: np.ndarray, wt: np.ndarray) -> np.ndarray:
    """Albedo of the board at (s, t) given the pixel footprint (ws, wt) in mm."""
    sq = board.square_mm
    u = (s - board.first_corner[0]) / sq
    v = (t - board.first_corner[1]) / sq
    cols, rows = board.corners
    c = _soft_sign(u, ws / sq) * _soft_sign(v, wt / sq)
    inside_s = np.clip((np.minimum(u + 1, cols - u) * sq) / np.maximum(ws, 1e-6) + 0.5, 0, 1)
    inside_t = np.clip((np.minimum(v + 1, rows - v) * sq) / np.maximum(wt, 1e-6) + 0.5, 0, 1)
    squares = 0.47 + 0.40 * c  # black 0.07, white 0.87
    inside = inside_s * inside_t
    return inside * squares + (1 - inside) * 0.87


def _bilinear(fields: np.ndarray, st: np.ndarray, lo: np.ndarray) -> np.ndarray:
    """Mesh fields (Nt, Ns, C) interpolated in double precision at material points st (P, 2): (P, C)."""
    nt, ns, c = fields.shape
    m = (st - lo) / MESH_STEP_MM
    mx, my = np.clip(m[:, 0], 0, ns - 1.000001), np.clip(m[:, 1], 0, nt - 1.000001)
    ix, iy = mx.astype(np.int64), my.astype(np.int64)
    fx, fy = (mx - ix)[:, None], (my - iy)[:, None]
    flat = fields.reshape(-1, c)
    i00 = iy * ns + ix
    top = np.take(flat, i00, axis=0) * (1 - fx) + np.take(flat, i00 + 1, axis=0) * fx
    bottom = np.take(flat, i00 + ns, axis=0) * (1 - fx) + np.take(flat, i00 + ns + 1, axis=0) * fx
    return top * (1 - fy) + bottom * fy


def board_mesh(board: Board, surface: Surface) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The render mesh: s axis (Ns,), t axis (Nt,), board-frame points (Nt, Ns, 3); axes contain 0."""
    hs, ht = board.half_extent
    ns, nt = int(np.ceil(hs / MESH_STEP_MM)) + 4, int(np.ceil(ht / MESH_STEP_MM)) + 4
    s_axis = np.arange(-ns, ns + 1) * MESH_STEP_MM
    t_axis = np.arange(-nt, nt + 1) * MESH_STEP_MM
    return s_axis, t_axis, surface.grid(s_axis, t_axis)


def render_view(
    camera: Camera,
    board: Board,
    mesh: tuple[np.ndarray, np.ndarray, np.ndarray],
    pose: Pose,
    look: Look,
    rng: np.random.Generator,
    seed: int = 0,
) -> np.ndarray:
    """One 8-bit grey image (h, w) of the board (its board_mesh) seen by the camera."""
    hs, ht = board.half_extent
    s_axis, t_axis, board_pts = mesh
    ss, tt = np.meshgrid(s_axis, t_axis)  # (Nt, Ns)
    cam_pts = camera.to_camera(pose.apply(board_pts))  # (Nt, Ns, 3)
    n_mesh = cam_pts[..., :2] / cam_pts[..., 2:3]  # normalised image coordinates
    dn_dt, dn_ds = np.gradient(n_mesh, MESH_STEP_MM, axis=(0, 1))
    det = dn_ds[..., 0] * dn_dt[..., 1] - dn_dt[..., 0] * dn_ds[..., 1]
    det = np.where(np.abs(det) < 1e-12, 1e-12, det)
    jinv = np.stack([dn_dt[..., 1], -dn_dt[..., 0], -dn_ds[..., 1], dn_ds[..., 0]], axis=-1) / det[..., None]
    # jinv: d(s, t)/d(n), (Nt, Ns, 4) = (ds/dnx, ds/dny, dt/dnx, dt/dny)

    normal = np.cross(np.gradient(board_pts, axis=1), np.gradient(board_pts, axis=0))
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    light = np.asarray(look.light_dir) / np.linalg.norm(look.light_dir)
    shade_mesh = 0.55 + 0.45 * np.clip(normal @ light, 0, 1)

    fields = np.concatenate([n_mesh, jinv], axis=-1)  # (Nt, Ns, 6)
    rays_all = camera.pixel_rays().astype(np.float64)  # (h, w, 2)
    lo_n, hi_n = n_mesh.reshape(-1, 2).min(0), n_mesh.reshape(-1, 2).max(0)
    margin = 4.0 / camera.K[0, 0]
    near = np.all((rays_all > lo_n - margin) & (rays_all < hi_n + margin), axis=-1)  # pixels that may see the board
    rays = rays_all[near]  # (P, 2)
    sample = n_mesh[::8, ::8].reshape(-1, 2)
    target = np.stack([ss[::8, ::8].ravel(), tt[::8, ::8].ravel()], axis=1)
    homography, _ = cv2.findHomography(sample, target, 0)
    st = cv2.perspectiveTransform(rays.reshape(-1, 1, 2), homography).reshape(-1, 2)
    lo = np.array([s_axis[0], t_axis[0]])
    for _ in range(NEWTON_STEPS):
        at = _bilinear(fields, st, lo)
        r = rays - at[:, 0:2]
        st = st + np.stack([at[:, 2] * r[:, 0] + at[:, 3] * r[:, 1], at[:, 4] * r[:, 0] + at[:, 5] * r[:, 1]], -1)
    at = np.concatenate([_bilinear(fields, st, lo), _bilinear(shade_mesh[..., None], st, lo)], axis=1)
    pixel = 1.0 / camera.K[0, 0]  # one pixel in normalised units
    ws = (np.abs(at[:, 2]) + np.abs(at[:, 3])) * pixel
    wt = (np.abs(at[:, 4]) + np.abs(at[:, 5])) * pixel
    s, t, shade = st[:, 0], st[:, 1], at[:, 6]
    coverage = np.clip((hs - np.abs(s)) / ws + 0.5, 0, 1) * np.clip((ht - np.abs(t)) / wt + 0.5, 0, 1)
    converged = np.linalg.norm(rays - at[:, 0:2], axis=-1) < 0.01 * pixel
    coverage = np.where(converged, coverage, 0.0)

    albedo = _checker(board, s, t, ws, wt) * shade
    image = _background(camera.size, seed).astype(np.float64)
    image[near] = coverage * albedo + (1 - coverage) * image[near]
    h, w = image.shape
    gx, gy = look.gradient
    ramp = 1.0 + gx * (np.arange(w) / w - 0.5)[None, :] + gy * (np.arange(h) / h - 0.5)[:, None]
    image = 255.0 * look.gain * image * ramp
    if look.blur_px > 0:
        image = cv2.GaussianBlur(image.astype(np.float32), (0, 0), look.blur_px)
    image = image + rng.normal(0, look.noise, image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class StereoShot:
    """A rendered pair and its ground truth: corners in the rig frame (N, 3) and in both images (N, 2)."""

    left: np.ndarray
    right: np.ndarray
    corners_rig_mm: np.ndarray
    corners_left_px: np.ndarray
    corners_right_px: np.ndarray


def render_pair(
    rig: StereoRig, board: Board, surface: Surface, pose: Pose, look: Look, rng: np.random.Generator
) -> StereoShot:
    """Both views of one scene, with ground-truth corners in OpenCV's row-major order."""
    seed = int(rng.integers(1 << 30))
    mesh = board_mesh(board, surface)
    left = render_view(rig.left, board, mesh, pose, look, rng, seed)
    right = render_view(rig.right, board, mesh, pose, look, rng, seed + 1)
    corners = pose.apply(surface.points(board.corner_positions()))
    return StereoShot(left, right, corners, rig.left.project(corners), rig.right.project(corners))
