"""A small numpy rasteriser for the navigation envs' ``rgb_array`` frames."""

from __future__ import annotations

import copy
import math

import numpy as np

#: Width and height of a frame, in pixels.
FRAME_SIZE = 256
#: A frame shows the square ``[-VIEW_EXTENT, VIEW_EXTENT]^2`` of the plane: the unit circle of goals, the sparse
#: reward radius around them and a margin.
VIEW_EXTENT = 1.3

Colour = tuple[int, int, int]


class Canvas:
    """
    An RGB frame of ``size x size`` pixels showing the square ``[-extent, extent]^2`` of the plane, ``y`` upwards.
    Sizes and positions are in world units unless a name ends in ``_px``.

    :param size: width and height in pixels
    :param extent: half-width of the square of the plane shown
    :param background: colour of the empty frame
    """

    def __init__(self, size: int = FRAME_SIZE, extent: float = VIEW_EXTENT, background: Colour = (255, 255, 255)):
        self.size, self.extent = size, extent
        self.scale = size / (2 * extent)  # pixels per world unit
        self.frame = np.empty((size, size, 3), dtype=np.uint8)
        self.frame[:] = background
        centres = (np.arange(size) + 0.5) / self.scale - extent
        # World coordinates of the pixel centres: x along columns, y along rows (row 0 at the top).
        self._x, self._y = centres, centres[::-1].copy()

    def copy(self) -> Canvas:
        """:return: a canvas with a copy of this one's frame (to draw on a background drawn once)"""
        twin = copy.copy(self)
        twin.frame = self.frame.copy()
        return twin

    def to_pixel(self, points: np.ndarray) -> np.ndarray:
        """:return: ``(..., 2)`` (row, column) pixel coordinates, as floats, of ``(..., 2)`` world points ``(x, y)``"""
        points = np.asarray(points, dtype=np.float64)
        return np.stack([(self.extent - points[..., 1]) * self.scale, (points[..., 0] + self.extent) * self.scale], -1)

    def _window(self, center: np.ndarray, reach: float) -> tuple[slice, slice]:
        """Rows and columns of the pixels within ``reach`` of ``center`` (clipped to the frame)."""
        row, col = self.to_pixel(center)
        reach_px = reach * self.scale + 1
        rows = slice(max(int(row - reach_px), 0), max(min(int(row + reach_px) + 1, self.size), 0))
        cols = slice(max(int(col - reach_px), 0), max(min(int(col + reach_px) + 1, self.size), 0))
        return rows, cols

    def disc(self, center: np.ndarray, radius: float, colour: Colour) -> None:
        """Fill the disc of ``radius`` around ``center``."""
        rows, cols = self._window(center, radius)
        dx, dy = self._x[cols][None, :] - center[0], self._y[rows][:, None] - center[1]
        self.frame[rows, cols][dx * dx + dy * dy <= radius * radius] = colour

    def ring(
        self,
        center: np.ndarray,
        radius: float,
        width_px: float,
        colour: Colour,
        angles: tuple[float, float] | None = None,
    ) -> None:
        """
        Draw the circle of ``radius`` around ``center``, ``width_px`` pixels wide.

        :param angles: draw only the arc from ``angles[0]`` to ``angles[1]`` radians (counter-clockwise); ``None``: all
        """
        half_width = width_px / (2 * self.scale)
        rows, cols = self._window(center, radius + half_width)
        dx, dy = self._x[cols][None, :] - center[0], self._y[rows][:, None] - center[1]
        mask = np.abs(np.sqrt(dx * dx + dy * dy) - radius) <= half_width
        if angles is not None:
            low, high = angles
            # As Arc.contains measures it: the angle from the start of the arc, in [0, 2 pi).
            mask &= (np.arctan2(dy, dx) - low) % (2 * math.pi) <= high - low
        self.frame[rows, cols][mask] = colour

    def polyline(self, points: np.ndarray, width_px: int, colour: Colour) -> None:
        """Draw the segments joining consecutive ``(n, 2)`` points, ``width_px`` pixels wide."""
        pixels = self.to_pixel(points)
        if len(pixels) < 2:
            return
        starts, ends = pixels[:-1], pixels[1:]
        longest = float(np.max(np.abs(ends - starts)))
        # Two samples per pixel along the longest segment leave no gaps in any segment.
        steps = np.linspace(0.0, 1.0, int(2 * longest) + 2)
        samples = starts[:, None, :] + steps[None, :, None] * (ends - starts)[:, None, :]  # (n - 1, samples, 2)
        offsets = np.arange(width_px) - (width_px - 1) // 2
        rows = np.floor(samples[..., 0]).astype(np.int64).reshape(-1, 1, 1) + offsets[None, :, None]
        cols = np.floor(samples[..., 1]).astype(np.int64).reshape(-1, 1, 1) + offsets[None, None, :]
        rows, cols = np.broadcast_arrays(rows, cols)
        inside = (rows >= 0) & (rows < self.size) & (cols >= 0) & (cols < self.size)
        self.frame[rows[inside], cols[inside]] = colour
