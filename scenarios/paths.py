"""A path along a chain of lanes, with the lane of every sample (routes, commands, the expert).

It lives here, not in the generator, because reading a stored scene needs it too: driving
commands come from the route's path (``scenarios.commands``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from scenarios.roadmap import RoadMap

PATH_SPACING = 0.5


@dataclasses.dataclass
class ReferencePath:
    """A densely sampled path with the lane each sample lies on.

    Attributes:
        points: (num_points, 2) positions in m, every ``PATH_SPACING`` m or so.
        s: (num_points,) arc length in m.
        lane_ids: Lane id per point.
        dead_end: Whether the path ends where the road ends (drivers stop before it).
    """

    points: np.ndarray
    s: np.ndarray
    lane_ids: list[str]
    dead_end: bool = False
    _spans: list | None = dataclasses.field(default=None, repr=False, compare=False)

    @classmethod
    def from_lanes(cls, roadmap: RoadMap, lane_ids: list[str], dead_end: bool = False) -> ReferencePath:
        """Concatenate lane centrelines, resampled every ``PATH_SPACING`` m."""
        points, labels = [], []
        for lane_id in lane_ids:
            center = roadmap.lane(lane_id).centerline
            pts = resample(center, PATH_SPACING)
            if points:
                pts = pts[1:]
            points.append(pts)
            labels += [lane_id] * len(pts)
        pts = np.concatenate(points)
        return cls(pts, arc_length(pts), labels, dead_end)

    @property
    def headings(self) -> np.ndarray:
        """(num_points,) tangent heading in rad."""
        d = np.gradient(self.points, axis=0)
        return np.arctan2(d[:, 1], d[:, 0])

    @property
    def curvature(self) -> np.ndarray:
        """(num_points,) signed curvature in 1/m."""
        h = np.unwrap(self.headings)
        return np.gradient(h) / np.maximum(np.gradient(self.s), 1e-6)

    def project(self, xy: np.ndarray) -> tuple[float, float]:
        """(arc length, signed lateral offset) of the closest path point to ``xy``."""
        i = int(np.argmin(np.sum((self.points - xy) ** 2, axis=1)))
        h = self.headings[i]
        d = xy - self.points[i]
        along = d[0] * np.cos(h) + d[1] * np.sin(h)
        lateral = -d[0] * np.sin(h) + d[1] * np.cos(h)
        return float(self.s[i] + along), float(lateral)

    def point_at(self, s: float) -> np.ndarray:
        """Position at arc length ``s`` (clamped to the path)."""
        s = float(np.clip(s, self.s[0], self.s[-1]))
        return np.array([np.interp(s, self.s, self.points[:, 0]), np.interp(s, self.s, self.points[:, 1])])

    def lane_at(self, s: float) -> str:
        """Lane id at arc length ``s``."""
        return self.lane_ids[int(np.clip(np.searchsorted(self.s, s), 0, len(self.s) - 1))]

    def lane_position(self, s: float) -> tuple[str, float]:
        """(lane id, arc length from where that lane starts on the path) at path arc length ``s``."""
        spans = self.lane_spans()
        for lane_id, start, _ in reversed(spans):
            if start <= s:
                return lane_id, s - start
        return spans[0][0], s - spans[0][1]

    def lane_spans(self) -> list[tuple[str, float, float]]:
        """(lane id, start s, end s) of each lane along the path."""
        if self._spans is None:
            spans = []
            start = 0
            for i in range(1, len(self.lane_ids) + 1):
                if i == len(self.lane_ids) or self.lane_ids[i] != self.lane_ids[start]:
                    # A lane starts at the joint with its predecessor (the shared point was dropped).
                    s0 = float(self.s[start - 1]) if start > 0 else float(self.s[0])
                    end = float(self.s[i]) if i < len(self.lane_ids) else float(self.s[-1])
                    spans.append((self.lane_ids[start], s0, end))
                    start = i
            self._spans = spans
        return self._spans


def arc_length(points: np.ndarray) -> np.ndarray:
    """(N,) cumulative Euclidean arc length of an (N, 2) polyline."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def resample(points: np.ndarray, spacing: float) -> np.ndarray:
    """A polyline resampled at (about) ``spacing`` m, both ends kept."""
    s = arc_length(points)
    n = max(2, int(np.ceil(s[-1] / spacing)) + 1)
    q = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(q, s, points[:, 0]), np.interp(q, s, points[:, 1])], axis=1)
