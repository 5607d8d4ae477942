"""A front camera: a pinhole model over a textured ground plane and shaded 3-D boxes.

The ground is a flat plane textured with the map (asphalt, lane markings, stop lines,
crosswalks) rasterised once per scene in tiles; every ground pixel's ray hits the plane at a
point precomputed per camera, so a frame is one gather plus a few dozen polygons for vehicles,
pedestrians, objects and traffic lights, drawn far to near and clipped at the near plane.
Frames are deterministic: the same state gives the same pixels.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools

import numpy as np
from PIL import Image, ImageDraw

from scenarios.roadmap import RoadMap
from scenarios.types import AgentType, LightState

SKY_TOP = np.array([112, 158, 214], dtype=np.float64)
SKY_HORIZON = np.array([196, 214, 232], dtype=np.float64)
GRASS = (92, 116, 72)
ASPHALT = (74, 74, 78)
MARKING = (236, 236, 230)
JUNCTION = (80, 80, 84)
SIDEWALK = (150, 148, 140)
YELLOW = (226, 190, 60)
AGENT_RGB = {
    AgentType.VEHICLE: (52, 96, 196),
    AgentType.PEDESTRIAN: (230, 130, 40),
    AgentType.BICYCLE: (150, 80, 200),
    AgentType.STATIC: (235, 120, 30),
}
AGENT_HEIGHT = {AgentType.VEHICLE: 1.55, AgentType.PEDESTRIAN: 1.75, AgentType.BICYCLE: 1.6, AgentType.STATIC: 0.8}
LIGHT_RGB = {
    LightState.GREEN: (40, 220, 70),
    LightState.YELLOW: (245, 200, 30),
    LightState.RED: (235, 30, 30),
    LightState.UNKNOWN: (90, 90, 90),
}
LIGHT_DIRECTION = np.array([-0.4, 0.3, 0.87])  # ego frame (x forward, y left, z up), normalised below


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """A pinhole camera fixed to the ego.

    Attributes:
        width: Image width in px.
        height: Image height in px.
        fov_deg: Horizontal field of view in degrees.
        mount_x: Camera position ahead of the rear axle in m.
        mount_z: Camera height above the ground in m.
        pitch_deg: Downward pitch in degrees.
        near: Near clipping distance in m.
        far: Farthest ground and objects drawn, in m.
    """

    width: int = 128
    height: int = 128
    fov_deg: float = 70.0
    mount_x: float = 1.8
    mount_z: float = 1.5
    pitch_deg: float = 4.0
    near: float = 0.3
    far: float = 120.0

    @property
    def focal(self) -> float:
        """Focal length in px."""
        return (self.width / 2.0) / np.tan(np.radians(self.fov_deg) / 2.0)


def _rotation(config: CameraConfig) -> np.ndarray:
    """Ego frame (x fwd, y left, z up) -> camera frame (x right, y down, z forward)."""
    base = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    p = np.radians(config.pitch_deg)
    pitch = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(p), -np.sin(p)], [0.0, np.sin(p), np.cos(p)]])
    return pitch @ base


def world_to_ego(points: np.ndarray, ego_state: np.ndarray) -> np.ndarray:
    """(N, 3) world points (x, y, z) -> ego frame at the rear axle."""
    c, s = np.cos(ego_state[2]), np.sin(ego_state[2])
    dx, dy = points[:, 0] - ego_state[0], points[:, 1] - ego_state[1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, points[:, 2]], axis=1)


def ego_to_camera(points: np.ndarray, config: CameraConfig) -> np.ndarray:
    """(N, 3) ego-frame points -> camera frame."""
    shifted = points - np.array([config.mount_x, 0.0, config.mount_z])
    return shifted @ _rotation(config).T


def project(world_points: np.ndarray, ego_state: np.ndarray, config: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (u, v) of world points, and whether each is in front of the near plane.

    u grows to the right, v downwards; the pixel (i, j) covers u in [j, j + 1), v in [i, i + 1).
    """
    cam = ego_to_camera(world_to_ego(np.atleast_2d(world_points).astype(np.float64), ego_state), config)
    front = cam[:, 2] > config.near
    z = np.where(front, cam[:, 2], 1.0)
    f = config.focal
    uv = np.stack([f * cam[:, 0] / z + config.width / 2.0, f * cam[:, 1] / z + config.height / 2.0], axis=1)
    return uv, front


@functools.lru_cache(maxsize=8)
def ground_rays(config: CameraConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pixel: ground point (forward, left) in the ego frame, whether the ray hits the ground, distance."""
    j, i = np.meshgrid(np.arange(config.width) + 0.5, np.arange(config.height) + 0.5)
    f = config.focal
    rays_cam = np.stack([(j - config.width / 2.0) / f, (i - config.height / 2.0) / f, np.ones_like(j)], axis=-1)
    rays_ego = rays_cam @ _rotation(config)  # inverse rotation (orthonormal)
    down = rays_ego[..., 2] < -1e-6
    t = np.where(down, -config.mount_z / np.where(down, rays_ego[..., 2], -1.0), 0.0)
    forward = config.mount_x + t * rays_ego[..., 0]
    left = t * rays_ego[..., 1]
    distance = np.hypot(forward - config.mount_x, left)
    hit = down & (distance < config.far)
    return np.where(hit, forward, 0.0), np.where(hit, left, 0.0), hit


# ---- map texture -----------------------------------------------------------------------


class MapTexture:
    """The map as a ground texture, rasterised lazily in square tiles (deterministic).

    Args:
        roadmap: The map.
        resolution: Metres per texel of the fine level.
        tile_m: Tile size in metres.
    """

    def __init__(self, roadmap: RoadMap, resolution: float = 0.125, tile_m: float = 64.0) -> None:
        self.roadmap = roadmap
        self.resolution = resolution
        self.tile_m = tile_m
        self.tile_px = round(tile_m / resolution)
        self._tiles: dict[tuple[int, int, int], np.ndarray] = {}

    def tile(self, tx: int, ty: int, level: int) -> np.ndarray:
        """(tile_px / 4^level)^2 x 3 uint8 tile; level 1 is 4x coarser (box-filtered)."""
        key = (tx, ty, level)
        if key not in self._tiles:
            fine = self._tiles.get((tx, ty, 0))
            if fine is None:
                fine = self._rasterise(tx, ty)
                self._tiles[(tx, ty, 0)] = fine
            if level:
                size = self.tile_px // 4
                self._tiles[key] = np.asarray(Image.fromarray(fine).resize((size, size), Image.Resampling.BOX))
        return self._tiles[key]

    @functools.cached_property
    def _layers(self) -> list[tuple[str, list[np.ndarray], np.ndarray, np.ndarray]]:
        """What a tile draws, in drawing order: (kind, shapes, (S, 2) lower and upper bounds)."""
        roadmap = self.roadmap
        rings = [np.vstack([a.polygon, a.polygon[:1]]) for a in roadmap.areas if a.layer.value == "roadblock"]
        layers = [
            ("sidewalk", [w.polygon for w in roadmap.walkways]),
            ("area", [a.polygon for a in roadmap.areas]),
            ("junction", [lane.polygon_coords for lane in roadmap.lanes if lane.is_intersection]),
            ("crosswalk", [w.polygon for w in roadmap.crosswalks]),
            *_markings(roadmap),
            ("ring", rings),
            ("stop", [line.points for line in roadmap.stop_lines]),
        ]
        return [
            (kind, shapes, *_bounds([np.asarray(shape, dtype=np.float64) for shape in shapes]))
            for kind, shapes in layers
        ]

    def _rasterise(self, tx: int, ty: int) -> np.ndarray:
        image = Image.new("RGB", (self.tile_px, self.tile_px), GRASS)
        draw = ImageDraw.Draw(image)
        origin = np.array([tx * self.tile_m, ty * self.tile_m])
        # Shapes wholly outside the tile (by more than the widest line) leave no texel: skip them.
        low, high = origin - 1.0, origin + self.tile_m + 1.0

        def px(points: np.ndarray) -> list[tuple[float, float]]:
            local = (np.asarray(points) - origin) / self.resolution
            return [(float(x), float(y)) for x, y in local]

        thin, thick = max(1, round(0.15 / self.resolution)), max(1, round(0.4 / self.resolution))
        for kind, shapes, lower, upper in self._layers:
            near = np.flatnonzero((upper >= low).all(axis=1) & (lower <= high).all(axis=1))
            for k in near:
                shape = shapes[k]
                if kind == "area":
                    draw.polygon(px(shape), fill=ASPHALT)
                elif kind == "sidewalk":
                    draw.polygon(px(shape), fill=SIDEWALK)
                elif kind == "junction":
                    draw.polygon(px(shape), fill=JUNCTION)
                elif kind == "crosswalk":
                    _zebra(draw, shape, px)
                else:
                    colour = YELLOW if kind == "yellow" else MARKING
                    draw.line(px(shape), fill=colour, width=thick if kind == "stop" else thin)
        return np.asarray(image)  # row = y, column = x (texture space)

    def sample(self, x: np.ndarray, y: np.ndarray, level: np.ndarray) -> np.ndarray:
        """(N, 3) uint8 texture colours at world points, nearest texel of the given level."""
        out = np.empty((x.shape[0], 3), dtype=np.uint8)
        tx, ty = np.floor(x / self.tile_m).astype(np.int64), np.floor(y / self.tile_m).astype(np.int64)
        keys = (tx * 1_000_003 + ty) * 2 + level
        order = np.argsort(keys, kind="stable")
        bounds = np.concatenate([[0], np.flatnonzero(np.diff(keys[order])) + 1, [len(order)]])
        for a, b in itertools.pairwise(bounds):
            idx = order[a:b]
            i0 = idx[0]
            lvl = int(level[i0])
            tile = self.tile(int(tx[i0]), int(ty[i0]), lvl)
            res = self.resolution * (4 if lvl else 1)
            n = tile.shape[0]
            col = np.clip(((x[idx] - tx[i0] * self.tile_m) / res).astype(np.int64), 0, n - 1)
            row = np.clip(((y[idx] - ty[i0] * self.tile_m) / res).astype(np.int64), 0, n - 1)
            out[idx] = tile[row, col]
        return out


def _bounds(shapes: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(S, 2) lower and upper corners of each shape's bounding box."""
    if not shapes:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.array([s.min(axis=0) for s in shapes]), np.array([s.max(axis=0) for s in shapes])


def _markings(roadmap) -> list[tuple[str, list[np.ndarray]]]:
    """Painted lines: an imported map's road lines by kind, else every road lane's boundaries dashed."""
    if not roadmap.road_lines:
        dashes = [
            dash
            for lane in roadmap.lanes
            if not lane.is_intersection
            for boundary in (lane.left_boundary, lane.right_boundary)
            for dash in _dashes(boundary, 3.0, 6.0)
        ]
        return [("dash", dashes)]
    white, yellow = [], []
    for line in roadmap.road_lines:
        pieces = _dashes(line.points, 3.0, 6.0) if line.kind.startswith("dashed") else [line.points]
        (yellow if "yellow" in line.kind else white).extend(pieces)
    return [("dash", white), ("yellow", yellow)]


def _dashes(line: np.ndarray, dash: float, gap: float) -> list[np.ndarray]:
    """Split a polyline into dash segments of ``dash`` m separated by ``gap`` m."""
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    out = []
    start = 0.0
    while start < s[-1]:
        q = np.linspace(start, min(start + dash, s[-1]), 4)
        out.append(np.stack([np.interp(q, s, line[:, 0]), np.interp(q, s, line[:, 1])], axis=1))
        start += dash + gap
    return out


def _zebra(draw: ImageDraw.ImageDraw, polygon: np.ndarray, px) -> None:
    """White stripes across a crosswalk, 0.5 m wide every metre."""
    a, b, c, d = polygon
    along = np.linalg.norm(d - a)
    for k in np.arange(0.25, along, 1.0):
        t0, t1 = k / along, min(k + 0.5, along) / along
        stripe = np.array([a + (d - a) * t0, b + (c - b) * t0, b + (c - b) * t1, a + (d - a) * t1])
        draw.polygon(px(stripe), fill=MARKING)


# ---- boxes -----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Box3D:
    """An upright box to draw: centre, heading, size and colour."""

    x: float
    y: float
    heading: float
    length: float
    width: float
    height: float
    rgb: tuple[int, int, int]
    z0: float = 0.0


_FACES = ((4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7))  # top, then four sides


def _clip_near(points: np.ndarray, near: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon (K, 3) to z >= near."""
    out = []
    for k in range(len(points)):
        a, b = points[k], points[(k + 1) % len(points)]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out)


class FrontCamera:
    """Renders the front camera for a world state.

    Args:
        roadmap: The scene's map (its texture is built lazily and cached here).
        config: Camera parameters.
    """

    def __init__(self, roadmap: RoadMap, config: CameraConfig = CameraConfig()) -> None:
        self.config = config
        self.texture = MapTexture(roadmap)
        self.roadmap = roadmap
        forward, left, hit = ground_rays(config)
        self._forward, self._left, self._hit = forward[hit], left[hit], hit
        self._level = (np.hypot(forward[hit] - config.mount_x, left[hit]) > 20.0).astype(np.int64)
        self._sky = self._sky_image()
        self._light = LIGHT_DIRECTION / np.linalg.norm(LIGHT_DIRECTION)

    def _sky_image(self) -> np.ndarray:
        rows = np.linspace(0.0, 1.0, self.config.height)[:, None, None]
        sky = SKY_TOP * (1 - rows) + SKY_HORIZON * rows
        return np.broadcast_to(sky, (self.config.height, self.config.width, 3)).astype(np.uint8)

    def render(self, ego_state: np.ndarray, boxes: list[Box3D]) -> np.ndarray:
        """(H, W, 3) uint8 image from the ego's rear-axle state and the boxes in the world."""
        image = self._sky.copy()
        c, s = np.cos(ego_state[2]), np.sin(ego_state[2])
        x = ego_state[0] + c * self._forward - s * self._left
        y = ego_state[1] + s * self._forward + c * self._left
        image[self._hit] = self.texture.sample(x, y, self._level)
        canvas = Image.fromarray(image)
        self._draw_boxes(ImageDraw.Draw(canvas), ego_state, boxes)
        return np.asarray(canvas)

    def _draw_boxes(self, draw: ImageDraw.ImageDraw, ego_state: np.ndarray, boxes: list[Box3D]) -> None:
        """Visible faces of every box, far to near; faces crossing the near plane are clipped."""
        if not boxes:
            return
        cfg = self.config
        params = np.array([[b.x, b.y, b.heading, b.length, b.width, b.height, b.z0] for b in boxes])
        centers = world_to_ego(np.column_stack([params[:, :2], np.zeros(len(boxes))]), ego_state)
        reach = np.hypot(params[:, 3], params[:, 4])
        keep = (
            (centers[:, 0] > -reach)
            & (centers[:, 0] < cfg.far)
            & (np.abs(centers[:, 1]) < centers[:, 0] * 1.6 + reach + 2.0)
        )
        if not keep.any():
            return
        idx = np.flatnonzero(keep)
        corners = _corners_many(params[idx])  # (B, 8, 3) world
        flat = world_to_ego(corners.reshape(-1, 3), ego_state).reshape(-1, 8, 3)
        eye = np.array([cfg.mount_x, 0.0, cfg.mount_z])
        faces = flat[:, np.array(_FACES)]  # (B, 5, 4, 3)
        normals = np.cross(faces[:, :, 1] - faces[:, :, 0], faces[:, :, 2] - faces[:, :, 0])
        facing = np.einsum("bfk,bfk->bf", normals, faces.mean(axis=2) - eye) < 0.0
        unit = normals / np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
        shade = 0.55 + 0.45 * np.maximum(0.0, unit @ self._light)
        cam = (faces - eye) @ _rotation(cfg).T  # (B, 5, 4, 3)
        in_front = cam[..., 2] >= cfg.near
        safe_z = np.where(in_front, cam[..., 2], 1.0)
        uv = cam[..., :2] / safe_z[..., None] * cfg.focal + np.array([cfg.width / 2.0, cfg.height / 2.0])
        order = np.argsort(-np.hypot(centers[idx, 0], centers[idx, 1]), kind="stable")
        for b in order:
            rgb = np.array(boxes[idx[b]].rgb, dtype=np.float64)
            for f in np.flatnonzero(facing[b]):
                if in_front[b, f].all():
                    points = uv[b, f]
                else:
                    clipped = _clip_near(cam[b, f], cfg.near)
                    if len(clipped) < 3:
                        continue
                    points = clipped[:, :2] / clipped[:, 2:3] * cfg.focal + np.array(
                        [cfg.width / 2.0, cfg.height / 2.0]
                    )
                color = tuple(int(v) for v in np.minimum(255.0, rgb * shade[b, f]))
                draw.polygon([(float(u), float(v)) for u, v in points], fill=color)


def _corners_many(params: np.ndarray) -> np.ndarray:
    """(B, 8, 3) corners of upright boxes from (x, y, heading, length, width, height, z0) rows."""
    c, s = np.cos(params[:, 2:3]), np.sin(params[:, 2:3])
    lon = np.array([0.5, -0.5, -0.5, 0.5]) * params[:, 3:4]
    lat = np.array([0.5, 0.5, -0.5, -0.5]) * params[:, 4:5]
    x = params[:, 0:1] + c * lon - s * lat
    y = params[:, 1:2] + s * lon + c * lat
    z0, z1 = params[:, 6:7] * np.ones(4), (params[:, 6:7] + params[:, 5:6]) * np.ones(4)
    bottom = np.stack([x, y, z0], axis=-1)
    top = np.stack([x, y, z1], axis=-1)
    return np.concatenate([bottom, top], axis=1)
