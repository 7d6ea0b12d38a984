"""Planar geometry shared by the aperture stages: discs, parts, and anti-aliased rasters.

All lengths are millimetres, origin at the mask's centre, x right, y up.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

#: Largest distance, mm, between a circle and the polygon standing in for it.
CIRCLE_TOLERANCE_MM = 1e-4


def circle_segments(radius: float, tolerance: float = CIRCLE_TOLERANCE_MM) -> int:
    """Number of chords that keep a polygon within ``tolerance`` of a circle.

    A multiple of 4, so that the polygon's bounding box is the circle's.
    """
    if radius <= tolerance:
        return 8
    return 4 * max(2, math.ceil(math.pi / math.acos(1 - tolerance / radius) / 4))


def disc(radius: float, centre: tuple[float, float] = (0.0, 0.0)) -> Polygon:
    """A finely discretised disc (chords within :data:`CIRCLE_TOLERANCE_MM` of the circle)."""
    n = circle_segments(radius)
    t = np.arange(n) * (2 * math.pi / n)
    return Polygon(np.column_stack([centre[0] + radius * np.cos(t), centre[1] + radius * np.sin(t)]))


def polygons(geom: BaseGeometry) -> list[Polygon]:
    """The non-empty polygons of a (Multi)Polygon or collection."""
    return [p for p in shapely.get_parts(geom) if isinstance(p, Polygon) and not p.is_empty]


def as_polygonal(geom: BaseGeometry) -> BaseGeometry:
    """Only the areal parts of a geometry: a Polygon when there is one, else a MultiPolygon."""
    parts = polygons(geom)
    return parts[0] if len(parts) == 1 else shapely.MultiPolygon(parts)


def boundary_segments(geom: BaseGeometry) -> np.ndarray:
    """All edges (m, 2, 2) of the rings of a polygonal geometry."""
    segments = []
    for poly in polygons(geom):
        for ring in (poly.exterior, *poly.interiors):
            xy = np.asarray(ring.coords)
            segments.append(np.stack([xy[:-1], xy[1:]], axis=1))
    return np.concatenate(segments) if segments else np.zeros((0, 2, 2))


def coverage_raster(geom: BaseGeometry, n: int, extent_mm: float, supersample: int = 8) -> np.ndarray:
    """Fraction of each pixel covered by ``geom`` over a centred square of side ``extent_mm``.

    Coverage is exact along x (each scanline's spans are integrated analytically) and
    sampled at ``supersample`` scanlines per pixel along y, so the total area is off by
    at most (pixel height / supersample) x (sum of the edges' x extents).

    Args:
        geom: polygonal geometry, mm.
        n: pixels per side; pixel (i, j) has its centre at
            x = -E/2 + (j + 0.5) E / n, y = +E/2 - (i + 0.5) E / n.
        extent_mm: side E of the square.
        supersample: scanlines per pixel row.

    Returns:
        (n, n) float32 in [0, 1]; row 0 is the top (+y), column 0 the left (-x).
    """
    if n < 1 or supersample < 1:
        raise ValueError(f"raster size and supersampling must be positive, got n={n}, supersample={supersample}")
    rows = n * supersample
    out = np.zeros((n, n + 1), dtype=np.float64)  # scanlines accumulate into their pixel row
    segments = boundary_segments(geom)
    if len(segments):
        # Pixel units: u along x from the left edge, v along y down from the top edge.
        scale = n / extent_mm
        u = (segments[..., 0] + extent_mm / 2) * scale
        v = (extent_mm / 2 - segments[..., 1]) * scale * supersample  # in scanline units
        v0, v1, u0, u1 = v[:, 0], v[:, 1], u[:, 0], u[:, 1]
        lo, hi = np.minimum(v0, v1), np.maximum(v0, v1)
        # Scanline r samples v = r + 0.5; an edge crosses it when lo <= r + 0.5 < hi.
        first = np.clip(np.ceil(lo - 0.5), 0, rows).astype(np.int64)
        last = np.clip(np.ceil(hi - 0.5), 0, rows).astype(np.int64)
        count = last - first
        edge = np.repeat(np.arange(len(segments)), count)
        offset = np.arange(edge.size) - np.repeat(np.cumsum(count) - count, count)  # 0, 1, .. within an edge
        row = first[edge] + offset
        t = (row + 0.5 - v0[edge]) / (v1[edge] - v0[edge])
        x = u0[edge] + t * (u1[edge] - u0[edge])
        order = np.lexsort((x, row))
        row, x = row[order], x[order]
        # Crossings alternate in/out along each scanline (rings of a valid polygon).
        a, b, pixel_row = x[0::2], x[1::2], row[0::2] // supersample
        _add_spans(out, pixel_row, a, -1.0 / supersample)
        _add_spans(out, pixel_row, b, +1.0 / supersample)
        out = np.cumsum(out[:, ::-1], axis=1)[:, ::-1]
    return np.clip(out[:, :n], 0.0, 1.0).astype(np.float32)


def _add_spans(acc: np.ndarray, row: np.ndarray, x: np.ndarray, sign: float) -> None:
    """Accumulate ``sign * clip(x - j, 0, 1)`` for every column j, as a right-to-left sum.

    ``acc[:, j]`` summed from the right gives, for a span start a and end b,
    clip(b - j, 0, 1) - clip(a - j, 0, 1): the span's exact overlap with column j.
    """
    n = acc.shape[1] - 1
    x = np.clip(x, 0.0, n)
    k = np.floor(x).astype(np.int64)
    frac = x - k
    full = k >= 1  # columns j < k are fully to the left of x
    np.add.at(acc, (row[full], k[full] - 1), sign)
    inside = k < n  # column k is partly covered
    # Store the fraction as a difference so the reverse cumulative sum leaves it in column k only.
    np.add.at(acc, (row[inside], k[inside]), sign * frac[inside])
    has_left = inside & (k >= 1)
    np.add.at(acc, (row[has_left], k[has_left] - 1), -sign * frac[has_left])
