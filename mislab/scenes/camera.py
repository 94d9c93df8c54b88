"""Pinhole camera: one primary ray through each pixel centre (the paper's one shading point per pixel)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PinholeCamera"]


@dataclass(frozen=True)
class PinholeCamera:
    """A pinhole camera looking from ``position`` at ``look_at``.

    position, look_at, up: world-space 3-vectors (metres). vertical_fov: full vertical field of
    view in degrees. width, height: image size in pixels. Pixel (row, column) = (0, 0) is the top
    left; pixel centres are at (column + 0.5, row + 0.5) on the image plane.
    """

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float]
    vertical_fov: float
    width: int
    height: int

    def __post_init__(self) -> None:
        """Checks every field (ValueError whose message starts with the field name)."""
        for name in ("position", "look_at", "up"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (3,) or not np.isfinite(value).all():
                raise ValueError(f"{name}: expected 3 finite numbers, got {getattr(self, name)!r}")
        if not (0.0 < self.vertical_fov < 180.0):
            raise ValueError(f"vertical_fov: expected degrees in (0, 180), got {self.vertical_fov}")
        if self.width < 1 or self.height < 1:
            raise ValueError(f"width/height: expected >= 1, got {self.width}x{self.height}")
        forward = np.subtract(self.look_at, self.position).astype(np.float64)
        up = np.asarray(self.up, dtype=np.float64)
        if np.linalg.norm(forward) == 0:
            raise ValueError(f"look_at: must differ from position (both {tuple(self.position)})")
        if np.linalg.norm(up) == 0:
            raise ValueError("up: must not be the zero vector")
        # sine of the angle between up and the view direction; below 1e-6 the image frame is undefined
        if np.linalg.norm(np.cross(forward, up)) <= 1e-6 * np.linalg.norm(forward) * np.linalg.norm(up):
            raise ValueError(f"up: {tuple(self.up)} is parallel to the viewing direction look_at - position = "
                             f"{tuple(float(x) for x in forward)}")

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(forward, right, true_up) orthonormal float64 3-vectors of the camera frame."""
        forward = np.subtract(self.look_at, self.position).astype(np.float64)
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, np.asarray(self.up, dtype=np.float64))
        right /= np.linalg.norm(right)
        true_up = np.cross(right, forward)
        return forward, right, true_up

    def primary_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """(origins [H*W, 3], unit directions [H*W, 3]) float64, row-major pixel order."""
        forward, right, true_up = self.basis()
        half_height = math.tan(math.radians(self.vertical_fov) / 2.0)
        half_width = half_height * self.width / self.height
        columns = (np.arange(self.width) + 0.5) / self.width * 2.0 - 1.0
        rows = 1.0 - (np.arange(self.height) + 0.5) / self.height * 2.0
        x = np.broadcast_to(columns[None, :] * half_width, (self.height, self.width)).reshape(-1)
        y = np.broadcast_to(rows[:, None] * half_height, (self.height, self.width)).reshape(-1)
        directions = forward[None, :] + x[:, None] * right[None, :] + y[:, None] * true_up[None, :]
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        origins = np.broadcast_to(np.asarray(self.position, dtype=np.float64), directions.shape).copy()
        return origins, directions
