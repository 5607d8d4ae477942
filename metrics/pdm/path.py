"""PDM-Closed's paths: the centreline and its lateral offsets (NAVSIM_SCORING.md 11.6)."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import shapely
import shapely.ops


@dataclasses.dataclass(frozen=True, eq=False)
class PdmPath:
    """A polyline of (x, y, heading) points with arc length, as NAVSIM's ``PDMPath``.

    Consecutive lanes share their joint point, so a centreline has zero-length steps; they are
    kept (the arc-length table then repeats a value), as NAVSIM keeps them.

    Attributes:
        points: (N, 3) x, y in m and heading in rad.
    """

    points: np.ndarray

    @functools.cached_property
    def progress(self) -> np.ndarray:
        """(N,) cumulative Euclidean arc length in m."""
        steps = np.hypot(np.diff(self.points[:, 0]), np.diff(self.points[:, 1]))
        return np.concatenate([[0.0], np.cumsum(steps)])

    @functools.cached_property
    def length(self) -> float:
        """Total length in m."""
        return float(self.progress[-1])

    @functools.cached_property
    def linestring(self) -> shapely.LineString:
        """The (x, y) polyline."""
        return shapely.LineString(self.points[:, :2])

    @functools.cached_property
    def _unwrapped(self) -> np.ndarray:
        out = self.points.copy()
        out[:, 2] = np.unwrap(out[:, 2])
        return out

    @functools.cached_property
    def _slopes(self) -> np.ndarray:
        """(N, 3) d(x, y, unwrapped heading)/d(arc length) of the segment ending at each point (row 0 unused).

        Computed once per path (the IDM unroll interpolates 41 times a proposal); a zero-length
        step gives NaN or inf here, as it would computed per query.
        """
        x, u = self.progress, self._unwrapped
        out = np.zeros_like(u)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[1:] = (u[1:] - u[:-1]) / (x[1:] - x[:-1])[:, None]
        return out

    def interpolate(self, distances: np.ndarray) -> np.ndarray:
        """(..., 3) poses at arc lengths ``distances``, clipped to [1e-5, length].

        Linear interpolation as scipy's ``interp1d`` does it (left-sided search), headings
        unwrapped and then wrapped again; a NaN from a zero-length step is replaced by 0.
        """
        # np.minimum/np.maximum rather than np.clip: the same values, without clip's overhead on
        # the one to five distances of each call.
        d = np.minimum(np.maximum(np.asarray(distances, dtype=np.float64), 1e-5), self.length)
        x = self.progress
        hi = np.minimum(np.maximum(np.searchsorted(x, d, side="left"), 1), len(x) - 1)
        lo = hi - 1
        with np.errstate(invalid="ignore"):
            out = self._slopes[hi] * (d - x[lo])[..., None] + self._unwrapped[lo]
        out[..., 2] = np.arctan2(np.sin(out[..., 2]), np.cos(out[..., 2]))
        out[np.isnan(out)] = 0.0
        return out

    def project(self, x: float, y: float) -> float:
        """Arc length of the point of the path nearest to (x, y) (shapely's ``project``)."""
        return float(self.linestring.project(shapely.Point(x, y)))

    def substring(self, start: float, end: float) -> shapely.LineString:
        """The path's points with arc length in [start, end] (both clipped), or shapely's substring."""
        start, end = float(np.clip(start, 0.0, self.length)), float(np.clip(end, 0.0, self.length))
        inside = (start <= self.progress) & (self.progress <= end)
        if inside.sum() > 1:
            return shapely.LineString(self.points[inside, :2])
        return shapely.ops.substring(self.linestring, start, end)

    def offset(self, lateral: float) -> PdmPath:
        """The path moved ``lateral`` metres to its left (negative: right), headings kept."""
        normal = self.points[:, 2] + np.pi / 2
        moved = self.points.copy()
        moved[:, 0] += lateral * np.cos(normal)
        moved[:, 1] += lateral * np.sin(normal)
        return PdmPath(moved)


def join_baselines(baselines: list[np.ndarray]) -> PdmPath:
    """The centreline: lane baselines concatenated, each with its own point headings."""
    return PdmPath(np.concatenate(baselines))
