"""An ego-centred bird's-eye raster: drivable area, lanes, agents, route and red lights.

The ego's rear axle is at the image centre, heading up (x forward = up, y left = left).
Each channel is a binary uint8 mask (0 or 255), drawn with PIL, deterministic.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from PIL import Image, ImageDraw

from scenarios.geometry import box_corners
from scenarios.roadmap import RoadMap

CHANNELS = ("drivable", "lanes", "agents", "route", "red_lights")


@dataclasses.dataclass(frozen=True)
class BevConfig:
    """Raster size and scale.

    Attributes:
        size: Height and width in px.
        resolution: Metres per pixel.
    """

    size: int = 128
    resolution: float = 0.5


class BevRaster:
    """Draws the BEV channels for a world state."""

    def __init__(self, roadmap: RoadMap, route_centerline: np.ndarray, config: BevConfig = BevConfig()) -> None:
        self.roadmap = roadmap
        self.route = route_centerline
        self.config = config
        self._reach = config.size * config.resolution  # anything farther than this is off-image

    def _to_px(self, points: np.ndarray, ego_state: np.ndarray) -> list[tuple[float, float]]:
        c, s = np.cos(ego_state[2]), np.sin(ego_state[2])
        dx, dy = points[:, 0] - ego_state[0], points[:, 1] - ego_state[1]
        forward, left = c * dx + s * dy, -s * dx + c * dy
        half = self.config.size / 2.0
        cols = half - left / self.config.resolution
        rows = half - forward / self.config.resolution
        return [(float(u), float(v)) for u, v in zip(cols, rows, strict=True)]

    def _near(self, points: np.ndarray, ego_state: np.ndarray) -> bool:
        """Whether the points' bounding box overlaps the (rotation-proof) square around the ego."""
        r = self._reach
        lo, hi = points.min(axis=0), points.max(axis=0)
        return bool(
            lo[0] < ego_state[0] + r
            and hi[0] > ego_state[0] - r
            and lo[1] < ego_state[1] + r
            and hi[1] > ego_state[1] - r
        )

    def render(self, ego_state: np.ndarray, agent_corners: np.ndarray, red_polygons: list[np.ndarray]) -> np.ndarray:
        """(size, size, 5) uint8 raster.

        Args:
            ego_state: (11,) rear-axle state.
            agent_corners: (N, 4, 2) boxes of the agents to draw.
            red_polygons: Rings of on-route connectors under a red light.
        """
        size = self.config.size
        layers = [Image.new("L", (size, size), 0) for _ in CHANNELS]
        draws = [ImageDraw.Draw(layer) for layer in layers]
        for area in self.roadmap.areas:
            if self._near(area.polygon, ego_state):
                draws[0].polygon(self._to_px(area.polygon, ego_state), fill=255)
        for lane in self.roadmap.lanes:
            if self._near(lane.polygon_coords, ego_state):
                for line in (lane.left_boundary, lane.right_boundary):
                    draws[1].line(self._to_px(line, ego_state), fill=255, width=1)
        for corners in agent_corners:
            draws[2].polygon(self._to_px(corners, ego_state), fill=255)
        draws[3].line(self._to_px(self.route, ego_state), fill=255, width=max(1, round(1.0 / self.config.resolution)))
        for ring in red_polygons:
            draws[4].polygon(self._to_px(ring, ego_state), fill=255)
        return np.stack([np.asarray(layer) for layer in layers], axis=-1)


def agent_boxes(x: np.ndarray, y: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """(N, 4, 2) corners of agent boxes."""
    if len(x) == 0:
        return np.zeros((0, 4, 2))
    return box_corners(x, y, heading, length, width)
