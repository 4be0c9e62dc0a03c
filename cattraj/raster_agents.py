"""Agent boxes with faded history, drawn the devkit's way on its canvas.

Which boxes (the devkit's ``AgentBoxesWithFadedHistory`` with ``PredictHelper.get_past_for_sample``):
every instance annotated at the sample, with its past annotations followed through ``ann_prev``
while they are less than ``history_seconds + 0.15`` s older (sample timestamps) and at most
``int(2 * history_seconds)`` of them; per instance the oldest box is drawn first and the current
one last, instances in the sample's annotation order (so a later agent may cover the target).

Where: as the devkit, on the target's canvas (global axes, the target at its centre): each box
centre is snapped to its canvas pixel with ``int``, ``cv2.boxPoints`` gives the corners of length
``size[1]`` along the heading and width ``size[0]``, the corners are truncated to integers and filled
with ``cv2.fillPoly``. The rasterizer then warps the touched part of the canvas into the window with
bilinear interpolation, as the devkit rotates its whole canvas (``cattraj.raster``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cattraj.raster_colours import TARGET_COLOUR, category_colour, faded_colours
from cattraj.raster_geometry import WindowGeometry
from cattraj.scene import Scene

#: The devkit's ``BUFFER`` of ``PredictHelper``: seconds added to the history window.
TIME_BUFFER_S = 0.15


@dataclass(frozen=True)
class SampleBoxes:
    """The boxes to draw at one sample, in the devkit's drawing order (``n`` boxes).

    Attributes:
        ann: ``(n,)`` annotation index of each box.
        instance: ``(n,)`` instance index of each box.
        xy: ``(n, 2)`` box centres, global frame, metres.
        yaw: ``(n,)`` headings, radians, global frame.
        size_wl: ``(n, 2)`` width and length, metres.
        colour_other: per box, its RGB colour when its instance is not the target.
        colour_target: per box, its RGB colour when it is (faded red).
        corner_terms: ``(n, 4)`` float32, the target-independent products of ``cv2.boxPoints`` at the
            raster's resolution: ``sin*0.5*width, cos*0.5*length, cos*0.5*width, sin*0.5*length``
            (pixels), with ``angle = -yaw``.
        radius: ``(n,)`` half-diagonal of each box, metres.
    """

    ann: np.ndarray
    instance: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    size_wl: np.ndarray
    colour_other: tuple[tuple[int, int, int], ...]
    colour_target: tuple[tuple[int, int, int], ...]
    corner_terms: np.ndarray
    radius: np.ndarray

    def __len__(self) -> int:
        return len(self.ann)


def history_chains(scene: Scene, sample_index: int, history_seconds: float) -> list[list[int]]:
    """Per annotation of the sample (in order): its annotations to draw, oldest first, current last."""
    current = scene.annotations_of_sample(sample_index)
    if history_seconds <= 0:
        return [[int(a)] for a in current]
    limit = history_seconds + TIME_BUFFER_S
    max_past = int(2 * history_seconds)
    t0 = int(scene.timestamps_us[sample_index])
    chains = []
    for a in current:
        past: list[int] = []
        cur = int(a)
        elapsed = 0.0
        while elapsed <= limit and len(past) < max_past:
            prev = int(scene.ann_prev[cur])
            if prev < 0:
                break
            cur = prev
            elapsed = abs(int(scene.timestamps_us[scene.ann_sample[cur]]) - t0) / 1e6
            if elapsed < limit:
                past.append(cur)
        chains.append(past[::-1] + [int(a)])
    return chains


def sample_boxes(scene: Scene, sample_index: int, history_seconds: float, resolution: float) -> SampleBoxes:
    """Every box drawn at ``sample_index`` (what the devkit draws for any target of that sample),
    for a raster of ``resolution`` metres per pixel."""
    chains = history_chains(scene, sample_index, history_seconds)
    anns = np.array([a for chain in chains for a in chain], dtype=np.int64)
    other: list[tuple[int, int, int]] = []
    target: list[tuple[int, int, int]] = []
    for chain in chains:
        category = scene.instance_categories[int(scene.ann_instance[chain[-1]])]
        other.extend(faded_colours(category_colour(category), len(chain)))
        target.extend(faded_colours(TARGET_COLOUR, len(chain)))
    yaw = scene.ann_yaw[anns] if len(anns) else np.zeros(0)
    size_wl = scene.ann_size[anns, :2] if len(anns) else np.zeros((0, 2))
    # cv2.boxPoints(((col, row), (length, width), -yaw in degrees)) in float32, as OpenCV computes it:
    # b = cos(angle) * 0.5, a = sin(angle) * 0.5, then products with its size (width = length here).
    angle = (-yaw * 180 / np.pi) * np.pi / 180.0
    b = np.cos(angle).astype(np.float32) * np.float32(0.5)
    a = np.sin(angle).astype(np.float32) * np.float32(0.5)
    width = (size_wl[:, 0] / resolution).astype(np.float32)  # cv2's size.height
    length = (size_wl[:, 1] / resolution).astype(np.float32)  # cv2's size.width
    terms = np.stack([a * width, b * length, b * width, a * length], axis=1).astype(np.float32)
    return SampleBoxes(
        ann=anns, instance=scene.ann_instance[anns].astype(np.int64) if len(anns) else np.zeros(0, np.int64),
        xy=scene.ann_translation[anns, :2] if len(anns) else np.zeros((0, 2)), yaw=yaw, size_wl=size_wl,
        colour_other=tuple(other), colour_target=tuple(target), corner_terms=terms.reshape(-1, 4),
        radius=np.hypot(size_wl[:, 0], size_wl[:, 1]) / 2)


def canvas_corners(boxes: SampleBoxes, geom: WindowGeometry, target_xy: np.ndarray,
                   which: np.ndarray | None = None) -> np.ndarray:
    """``(n, 4, 2)`` float64: the devkit's integer box corners on the target's canvas (``u``, ``v``),
    for all boxes or those indexed by ``which``.

    Emulates ``cv2.boxPoints`` in float32 (the same operations in the same order) on the ``int``
    snapped centre, then truncates like ``np.intp``.
    """
    res, half = geom.resolution, geom.half
    xy = boxes.xy if which is None else boxes.xy[which]
    terms = boxes.corner_terms if which is None else boxes.corner_terms[which]
    col = np.trunc(half + (xy[:, 0] - target_xy[0]) / res).astype(np.float32)
    row = np.trunc(half + (-(xy[:, 1] - target_xy[1]) / res)).astype(np.float32)
    aw, bl, bw, al = terms.T
    two = np.float32(2)
    pts = np.empty((len(col), 4, 2), dtype=np.float32)
    pts[:, 0, 0] = col - aw - bl
    pts[:, 0, 1] = row + bw - al
    pts[:, 1, 0] = col + aw - bl
    pts[:, 1, 1] = row - bw - al
    pts[:, 2, 0] = two * col - pts[:, 0, 0]
    pts[:, 2, 1] = two * row - pts[:, 0, 1]
    pts[:, 3, 0] = two * col - pts[:, 1, 0]
    pts[:, 3, 1] = two * row - pts[:, 1, 1]
    return np.trunc(pts).astype(np.float64)


Box = tuple[int, int, int, int]


def draw_boxes(canvas: np.ndarray, boxes: SampleBoxes, geom: WindowGeometry, target_instance: int,
               target_xy: np.ndarray, target_yaw: float,
               to_window: np.ndarray) -> tuple[list[Box], list[Box]] | None:
    """Fill the sample's boxes for one target into ``canvas`` (``(N, N, 3)`` uint8, all zero).

    The target instance's boxes are red (faded), the others by category; later boxes cover earlier
    ones. Only boxes that may reach the output window are drawn. ``to_window`` is the ``(2, 3)``
    canvas -> window map (:meth:`WindowGeometry.canvas_to_output`).

    Returns:
        None when nothing was drawn, else ``(window_boxes, canvas_boxes)``: output-window boxes
        ``(c0, r0, c1, r1)`` (end-exclusive) that together hold every pixel the drawn boxes reach
        after the bilinear warp (one per agent, or one for all when that is smaller), and the canvas
        boxes ``(u0, v0, u1, v1)`` that were drawn on (callers re-zero them).
    """
    if len(boxes) == 0:
        return None
    # Boxes near the window (2 px of slack for the snapping), in drawing order.
    which = np.flatnonzero(geom.in_window(boxes.xy, boxes.radius + 2 * geom.resolution,
                                          float(target_xy[0]), float(target_xy[1]), target_yaw))
    if len(which) == 0:
        return None
    corners = canvas_corners(boxes, geom, target_xy, which)
    pts = corners.astype(np.int32)
    instance = boxes.instance[which]
    is_target = (instance == target_instance).tolist()
    for k, p, t in zip(which.tolist(), pts, is_target):
        cv2.fillPoly(canvas, [p], boxes.colour_target[k] if t else boxes.colour_other[k])
    # Canvas boxes per agent (an agent's boxes are consecutive), and their images in the window (the
    # rotated canvas box holds all its corners).
    starts = np.flatnonzero(np.concatenate([[True], instance[1:] != instance[:-1]]))
    lo_can = np.minimum.reduceat(corners.min(axis=1), starts)
    hi_can = np.maximum.reduceat(corners.max(axis=1), starts)
    rect = np.stack([lo_can, np.stack([hi_can[:, 0], lo_can[:, 1]], 1), hi_can,
                     np.stack([lo_can[:, 0], hi_can[:, 1]], 1)], axis=1)
    out = rect @ to_window[:, :2].T + to_window[:, 2]
    n, size = geom.canvas_px, geom.size_px
    lo = np.clip(np.floor(out.min(axis=1)) - 2, 0, size).astype(np.int64)
    hi = np.clip(np.ceil(out.max(axis=1)) + 3, 0, size).astype(np.int64)
    ulo = np.clip(lo_can, 0, n).astype(np.int64)
    uhi = np.clip(hi_can + 1, 0, n).astype(np.int64)
    canvas_boxes = [(int(a), int(b), int(c), int(d)) for (a, b), (c, d) in zip(ulo, uhi)]
    area = np.clip(hi - lo, 0, None).prod(axis=1)
    keep = area > 0
    if not keep.any():
        for u0, v0, u1, v1 in canvas_boxes:
            canvas[v0:v1, u0:u1] = 0
        return None
    lo, hi = lo[keep], hi[keep]
    union_lo, union_hi = lo.min(axis=0), hi.max(axis=0)
    if int(area[keep].sum()) >= int((union_hi - union_lo).prod()):
        window_boxes = [(int(union_lo[0]), int(union_lo[1]), int(union_hi[0]), int(union_hi[1]))]
    else:
        window_boxes = [(int(a), int(b), int(c), int(d)) for (a, b), (c, d) in zip(lo, hi)]
    return window_boxes, canvas_boxes
