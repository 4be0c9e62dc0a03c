"""Where the raster's pixels lie in the world: the devkit's window conventions as affine maps.

The nuScenes devkit builds its raster on a square "canvas" of ``N = 2 * max(extents) / res`` pixels
centred on the target and aligned with the global axes (x right, y up, so canvas row ``v`` grows
with -y), draws lanes and agent boxes there at pixel positions ``floor(N/2 + dx/res)``,
``floor(N/2 - dy/res)``, rotates the canvas about its centre by ``pi/2 - yaw`` (heading up) and
crops ``rows [row_off, row_off + P)``, ``cols [col_off, col_off + P)``. Its polygon layers come from
``get_map_mask`` instead: output pixel ``(R, C)`` samples the target-frame point
``lx = (C + col_off) * k - S/2`` (metres to the right), ``ly = (N - 1 - R - row_off) * k - S/2``
(metres ahead) with ``S = 2 * max(extents)``, ``k = S / N``: the polygon layers sit one pixel higher
than the lanes and boxes (the target is at row ``N/2 - row_off`` for these, ``N/2 - 1 - row_off``
for the map).

:class:`WindowGeometry` turns those conventions into 2x3 affine matrices for a target at global
``(x, y, yaw)``: canvas -> output (to warp the per-sample lane and box canvases), and output ->
global grid pixel for the polygon layers and for the lane-heading image (for ``cv2.warpAffine`` with
``WARP_INVERSE_MAP``). Output pixel centres are integer coordinates (OpenCV's convention).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Mean offset of the devkit's ``floor`` when it snaps lane points to canvas pixels.
_FLOOR_BIAS = 0.5


def _int_px(value: float) -> int:
    """``int(value)`` as the devkit computes it, robust to float noise of exact integers."""
    nearest = round(value)
    if abs(value - nearest) < 1e-6:
        return int(nearest)
    return int(value)


def _homogeneous(m: np.ndarray) -> np.ndarray:
    out = np.zeros(m.shape[:-2] + (3, 3))
    out[..., :2, :] = m
    out[..., 2, 2] = 1.0
    return out


@dataclass(frozen=True)
class WindowGeometry:
    """The devkit's canvas constants for one raster size and extent.

    Attributes:
        size_px: P, the output side in pixels.
        resolution: metres per output pixel.
        canvas_px: N, the devkit canvas side in pixels.
        col_off / row_off: the devkit's crop offsets in the canvas.
    """

    size_px: int
    resolution: float
    meters_ahead: float
    meters_behind: float
    meters_left: float
    meters_right: float
    canvas_px: int
    col_off: int
    row_off: int

    @classmethod
    def of(cls, size_px: int, meters_ahead: float, meters_behind: float, meters_left: float,
           meters_right: float) -> "WindowGeometry":
        res = (meters_ahead + meters_behind) / size_px
        extent = max(meters_ahead, meters_behind, meters_left, meters_right)
        n = _int_px(2 * extent / res)
        return cls(size_px=size_px, resolution=res, meters_ahead=meters_ahead, meters_behind=meters_behind,
                   meters_left=meters_left, meters_right=meters_right, canvas_px=n, col_off=_int_px(n / 2 - meters_left / res),
                   row_off=_int_px(n / 2 - meters_ahead / res))

    @property
    def extent(self) -> float:
        """The largest of the four extents, metres (half the canvas side)."""
        return max(self.meters_ahead, self.meters_behind, self.meters_left, self.meters_right)

    @property
    def half(self) -> float:
        """The canvas centre (both axes), in canvas pixels: where the target sits."""
        return self.canvas_px / 2

    # -- canvas -> output ------------------------------------------------------------------------
    def canvas_to_output(self, yaw: np.ndarray) -> np.ndarray:
        """``(..., 2, 3)``: the devkit's ``getRotationMatrix2D(centre, pi/2 - yaw)`` minus the crop offset."""
        theta = np.pi / 2 - np.asarray(yaw, dtype=np.float64)
        # getRotationMatrix2D takes degrees; go through them as the devkit does.
        theta = np.deg2rad(np.rad2deg(theta))
        a, b = np.cos(theta), np.sin(theta)
        c = self.half
        m = np.empty(theta.shape + (2, 3))
        m[..., 0, 0], m[..., 0, 1], m[..., 0, 2] = a, b, (1 - a) * c - b * c - self.col_off
        m[..., 1, 0], m[..., 1, 1], m[..., 1, 2] = -b, a, b * c + (1 - a) * c - self.row_off
        return m

    # -- output -> global grid ---------------------------------------------------------------------
    @staticmethod
    def _world_to_grid(grid_res: float, grid_origin: tuple[float, float]) -> np.ndarray:
        """World metres -> pixel of a grid whose pixel (0, 0) samples ``grid_origin`` (metres)."""
        x0, y0 = grid_origin
        return np.array([[1 / grid_res, 0, -x0 / grid_res], [0, 1 / grid_res, -y0 / grid_res], [0, 0, 1.0]])

    def static_to_grid(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, grid_res: float,
                       grid_origin: tuple[float, float]) -> np.ndarray:
        """``(..., 2, 3)``: output pixel ``(C, R)`` -> global grid pixel ``(j, i)`` for the polygon layers."""
        x, y, yaw = (np.asarray(v, dtype=np.float64) for v in (x, y, yaw))
        n = self.canvas_px
        side = 2 * self.extent
        k = side / n
        # (C, R) -> target frame (lx right, ly ahead).
        local = np.array([[k, 0, k * self.col_off - side / 2],
                          [0, -k, k * (n - 1 - self.row_off) - side / 2],
                          [0, 0, 1.0]])
        s, c = np.sin(yaw), np.cos(yaw)
        world = np.zeros(yaw.shape + (3, 3))
        world[..., 0, 0], world[..., 0, 1], world[..., 0, 2] = s, c, x
        world[..., 1, 0], world[..., 1, 1], world[..., 1, 2] = -c, s, y
        world[..., 2, 2] = 1.0
        full = self._world_to_grid(grid_res, grid_origin) @ world @ local
        return full[..., :2, :]

    def lanes_to_grid(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, grid_res: float,
                      grid_origin: tuple[float, float]) -> np.ndarray:
        """``(..., 2, 3)``: output pixel -> global grid pixel for what the devkit draws on its canvas.

        Inverts the rotation and crop, undoes the mean half-pixel of the devkit's ``floor`` snapping,
        then maps canvas pixels to world metres (``dx = (u - N/2) res``, ``dy = -(v - N/2) res``).
        """
        x, y, yaw = (np.asarray(v, dtype=np.float64) for v in (x, y, yaw))
        inv = np.linalg.inv(_homogeneous(self.canvas_to_output(yaw)))
        res, h = self.resolution, self.half
        canvas_to_world = np.zeros(yaw.shape + (3, 3))
        canvas_to_world[..., 0, 0] = res
        canvas_to_world[..., 0, 2] = x + (_FLOOR_BIAS - h) * res
        canvas_to_world[..., 1, 1] = -res
        canvas_to_world[..., 1, 2] = y - (_FLOOR_BIAS - h) * res
        canvas_to_world[..., 2, 2] = 1.0
        full = self._world_to_grid(grid_res, grid_origin) @ canvas_to_world @ inv
        return full[..., :2, :]

    def window_radius_m(self) -> float:
        """Distance from the target to the farthest corner of the output window, metres."""
        return math.hypot(max(self.meters_ahead, self.meters_behind) + self.resolution,
                          max(self.meters_left, self.meters_right) + self.resolution)
