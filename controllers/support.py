"""Support polygons as half-planes A z <= b: one sole rectangle, or the hull of both soles."""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from .footsteps import Footstep
from .rotations import rot2


def sole_corners(step: Footstep, half_size: tuple[float, float]) -> np.ndarray:
    hx, hy = half_size
    local = np.array([[hx, hy], [hx, -hy], [-hx, -hy], [-hx, hy]])
    return step.xy + local @ rot2(step.yaw).T


def rectangle_halfplanes(step: Footstep, half_size: tuple[float, float],
                         margin: float) -> tuple[np.ndarray, np.ndarray]:
    hx, hy = half_size[0] - margin, half_size[1] - margin
    R = rot2(step.yaw)
    normals = np.array([R[:, 0], -R[:, 0], R[:, 1], -R[:, 1]])
    b = normals @ step.xy + np.array([hx, hx, hy, hy])
    return normals, b


def hull_halfplanes(steps: list[Footstep], half_size: tuple[float, float],
                    margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of several sole rectangles, each edge moved inward by `margin`."""
    points = np.vstack([sole_corners(s, half_size) for s in steps])
    hull = ConvexHull(points)
    normals = hull.equations[:, :2]           # n . z + c <= 0 inside, with |n| = 1
    b = -hull.equations[:, 2] - margin
    return normals, b


def inside(normals: np.ndarray, b: np.ndarray, z: np.ndarray, tol: float = 1e-9) -> bool:
    return bool(np.all(normals @ z <= b + tol))
