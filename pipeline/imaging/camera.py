"""Pixel ↔ lens-frame geometry of the camera.

The lens frame has its origin at the lens apex, x along sliding.  Image x runs along columns,
y along rows, pixel centres at integer coordinates, origin at the centre of the top-left pixel.
The image centre sits at ``center_m`` in the lens frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class CameraGeometry:
    """Mapping between pixel coordinates and the lens frame (m)."""

    pixel_size_m: float
    width_px: int
    height_px: int
    center_m: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def from_scene(cls, scene) -> CameraGeometry:
        c = scene.camera
        return cls(c.pixel_size_m, c.width_px, c.height_px, tuple(c.field_center_m))

    def to_px(self, xy_m: NDArray) -> NDArray[np.float64]:
        """Lens-frame positions (N, 2), m → pixel coordinates (N, 2)."""
        xy_m = np.asarray(xy_m, float)
        c = np.array([(self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0])
        return (xy_m - np.asarray(self.center_m)) / self.pixel_size_m + c

    def to_m(self, xy_px: NDArray) -> NDArray[np.float64]:
        """Pixel coordinates (N, 2) → lens-frame positions (N, 2), m."""
        xy_px = np.asarray(xy_px, float)
        c = np.array([(self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0])
        return (xy_px - c) * self.pixel_size_m + np.asarray(self.center_m)

    def field_m(self) -> tuple[float, float, float, float]:
        """Lens-frame box (x0, x1, y0, y1) seen by the camera, m (pixel edges)."""
        hw = 0.5 * self.width_px * self.pixel_size_m
        hh = 0.5 * self.height_px * self.pixel_size_m
        return (self.center_m[0] - hw, self.center_m[0] + hw,
                self.center_m[1] - hh, self.center_m[1] + hh)
