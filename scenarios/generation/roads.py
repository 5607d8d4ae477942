"""Road families built on highway-env lane classes.

Each builder returns a :class:`RoadDesign`: a highway-env ``RoadNetwork`` plus what highway-env
does not model (junction membership, right-of-way ranks, light groups, stop lines, crosswalks)
and named lane paths the scenario recipes drive on. Designs are built in a canonical frame and
then moved rigidly to a random pose, so maps come in every orientation.

Conventions: lane index 0 is the rightmost lane of a roadblock (right-hand traffic, math frame);
junction arm ``k`` lies at angle ``k * 90`` degrees from the junction centre.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, LineType, SineLane, StraightLane
from highway_env.road.road import RoadNetwork

from scenarios.hwenv import FastNetwork

LaneIndex = tuple[str, str, int]

HIGHWAY_SPEED = 29.0
URBAN_SPEED = 13.9
LANE_WIDTH = 3.5


@dataclasses.dataclass
class LaneMeta:
    """What we know about a lane beyond its geometry.

    Attributes:
        speed_limit: m/s.
        is_intersection: Lane connector inside a junction.
        light_group: Controlling light group or -1.
        junction: Junction name for connectors ("" otherwise).
        rank: Right-of-way rank among conflicting connectors (higher goes first).
        forbidden: Background traffic may not change into it (acceleration lanes).
    """

    speed_limit: float
    is_intersection: bool = False
    light_group: int = -1
    junction: str = ""
    rank: int = 0
    forbidden: bool = False


@dataclasses.dataclass
class RoadDesign:
    """A built road family.

    Attributes:
        family: Family name.
        network: The highway-env lane graph.
        meta: Per-lane metadata keyed by highway-env lane index.
        stop_lines: (approach lane, arc length of the line, light group).
        crosswalks: (4, 2) corner arrays.
        signalised: Whether junctions are light-controlled (else right of way by rank).
        paths: Named lane paths (lists of lane indices) for recipes.
        info: Family parameters recipes may need (lane counts, junction size, ...).
    """

    family: str
    network: RoadNetwork
    meta: dict[LaneIndex, LaneMeta]
    stop_lines: list[tuple[LaneIndex, float, int]] = dataclasses.field(default_factory=list)
    crosswalks: list[np.ndarray] = dataclasses.field(default_factory=list)
    signalised: bool = False
    paths: dict[str, list[LaneIndex]] = dataclasses.field(default_factory=dict)
    info: dict = dataclasses.field(default_factory=dict)

    def add(self, start: str, end: str, lane: AbstractLane, meta: LaneMeta) -> LaneIndex:
        """Add a lane and return its index."""
        lane.speed_limit = meta.speed_limit
        lane.forbidden = meta.forbidden
        self.network.add_lane(start, end, lane)
        index = (start, end, len(self.network.graph[start][end]) - 1)
        self.meta[index] = meta
        return index

    def lane(self, index: LaneIndex) -> AbstractLane:
        """The highway-env lane at ``index``."""
        return self.network.get_lane(index)


def _design(family: str, **kwargs) -> RoadDesign:
    return RoadDesign(family=family, network=FastNetwork(), meta={}, **kwargs)


# ---- rigid placement ---------------------------------------------------------------------


def _rotate(points: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    pts = np.asarray(points, dtype=np.float64)
    return np.stack([c * pts[..., 0] - s * pts[..., 1], s * pts[..., 0] + c * pts[..., 1]], axis=-1)


def moved_lane(lane: AbstractLane, angle: float, offset: np.ndarray) -> AbstractLane:
    """A copy of ``lane`` rotated by ``angle`` about the origin, then translated by ``offset``."""
    common = {
        "width": lane.width,
        "line_types": lane.line_types,
        "forbidden": lane.forbidden,
        "speed_limit": lane.speed_limit,
    }
    if isinstance(lane, SineLane):
        return SineLane(
            _rotate(lane.start, angle) + offset,
            _rotate(lane.end, angle) + offset,
            lane.amplitude,
            lane.pulsation,
            lane.phase,
            **common,
        )
    if isinstance(lane, StraightLane):
        return StraightLane(_rotate(lane.start, angle) + offset, _rotate(lane.end, angle) + offset, **common)
    if isinstance(lane, CircularLane):
        return CircularLane(
            _rotate(lane.center, angle) + offset,
            lane.radius,
            lane.start_phase + angle,
            lane.end_phase + angle,
            clockwise=lane.clockwise,
            **common,
        )
    raise TypeError(f"cannot move a {type(lane).__name__}")


def place(design: RoadDesign, rng: np.random.Generator) -> RoadDesign:
    """Move a canonical design to a random pose (rotation in [0, 2 pi), offset within 400 m)."""
    angle = float(rng.uniform(0.0, 2.0 * np.pi))
    offset = rng.uniform(-400.0, 400.0, size=2)
    network = FastNetwork()
    for start, ends in design.network.graph.items():
        for end, lanes in ends.items():
            for lane in lanes:
                network.add_lane(start, end, moved_lane(lane, angle, offset))
    design.network = network
    design.crosswalks = [_rotate(c, angle) + offset for c in design.crosswalks]
    design.info["placement"] = (angle, offset)
    return design


# ---- highways ----------------------------------------------------------------------------

_S, _C, _N = LineType.STRIPED, LineType.CONTINUOUS_LINE, LineType.NONE


def _walk_straight(pose: np.ndarray, length: float) -> np.ndarray:
    return np.array([pose[0] + length * np.cos(pose[2]), pose[1] + length * np.sin(pose[2]), pose[2]])


def _add_straight_block(design, start, end, pose, length, lanes, width, meta_fn):
    normal = np.array([-np.sin(pose[2]), np.cos(pose[2])])
    for i in range(lanes):
        a = pose[:2] + i * width * normal
        b = a + length * np.array([np.cos(pose[2]), np.sin(pose[2])])
        design.add(start, end, StraightLane(a, b, width=width, line_types=_line_types(i, lanes)), meta_fn(i))
    return _walk_straight(pose, length)


def _add_arc_block(design, start, end, pose, radius, turn, lanes, width, meta_fn):
    """Lanes following an arc of the rightmost lane with ``radius`` and signed ``turn`` (left > 0)."""
    normal = np.array([-np.sin(pose[2]), np.cos(pose[2])])
    side = 1.0 if turn > 0 else -1.0
    center = pose[:2] + side * radius * normal
    phase0 = pose[2] - side * np.pi / 2
    for i in range(lanes):
        r = radius - side * i * width
        lane = CircularLane(
            center, r, phase0, phase0 + turn, clockwise=turn > 0, width=width, line_types=_line_types(i, lanes)
        )
        design.add(start, end, lane, meta_fn(i))
    end_point = center + radius * np.array([np.cos(phase0 + turn), np.sin(phase0 + turn)])
    return np.array([end_point[0], end_point[1], pose[2] + turn])


def _line_types(i: int, lanes: int) -> tuple[int, int]:
    return (_C if i == lanes - 1 else _S, _C if i == 0 else _N)


def straight_highway(rng: np.random.Generator) -> RoadDesign:
    """A multi-lane straight highway, 1 km in five 200 m roadblocks."""
    lanes = int(rng.integers(2, 5))
    width = float(rng.uniform(3.5, 3.8))
    speed = float(rng.choice([25.0, 27.8, HIGHWAY_SPEED]))
    design = _design("straight_highway", info={"lanes": lanes, "width": width, "speed_limit": speed})
    pose = np.array([0.0, 0.0, 0.0])
    nodes = [f"h{i}" for i in range(6)]
    for a, b in itertools.pairwise(nodes):
        pose = _add_straight_block(design, a, b, pose, 200.0, lanes, width, lambda i: LaneMeta(speed))
    _highway_paths(design, nodes, lanes)
    return place(design, rng)


def curved_highway(rng: np.random.Generator) -> RoadDesign:
    """A multi-lane highway alternating straights and arcs (radius 320-700 m)."""
    lanes = int(rng.integers(2, 4))
    width = float(rng.uniform(3.5, 3.8))
    speed = float(rng.choice([25.0, 27.8]))
    design = _design("curved_highway", info={"lanes": lanes, "width": width, "speed_limit": speed})
    pose = np.array([0.0, 0.0, 0.0])
    sign = float(rng.choice([-1.0, 1.0]))
    pieces = [("s", 150.0), ("a", sign), ("s", 120.0), ("a", -sign), ("s", 150.0), ("a", sign), ("s", 150.0)]
    nodes = [f"h{i}" for i in range(len(pieces) + 1)]
    for (kind, value), (a, b) in zip(pieces, itertools.pairwise(nodes), strict=False):
        if kind == "s":
            pose = _add_straight_block(design, a, b, pose, value, lanes, width, lambda i: LaneMeta(speed))
        else:
            radius = float(rng.uniform(320.0, 700.0)) + (lanes * width if value < 0 else 0.0)
            turn = value * float(rng.uniform(0.25, 0.55))
            pose = _add_arc_block(design, a, b, pose, radius, turn, lanes, width, lambda i: LaneMeta(speed))
    _highway_paths(design, nodes, lanes)
    return place(design, rng)


def _highway_paths(design: RoadDesign, nodes: list[str], lanes: int) -> None:
    design.info["segments"] = list(itertools.pairwise(nodes))
    for i in range(lanes):
        design.paths[f"lane{i}"] = [(a, b, i) for a, b in design.info["segments"]]


def _on_ramp(design: RoadDesign, x_join: float, width: float, ramp_speed: float) -> None:
    """The merge's ramp: a straight approach (r0>r1) and a sine lane (r1>b) joining at ``x_join``."""
    amplitude, sine_length = 5.5, 110.0
    y_ramp = -width - 2 * amplitude
    design.add(
        "r0",
        "r1",
        StraightLane(
            [x_join - sine_length - 150.0, y_ramp], [x_join - sine_length, y_ramp], width=width, line_types=(_C, _C)
        ),
        LaneMeta(ramp_speed),
    )
    design.add(
        "r1",
        "b",
        SineLane(
            [x_join - sine_length, y_ramp + amplitude],
            [x_join, y_ramp + amplitude],
            amplitude,
            np.pi / sine_length,
            -np.pi / 2,
            width=width,
            line_types=(_C, _C),
        ),
        LaneMeta(ramp_speed),
    )


def merge_highway(rng: np.random.Generator) -> RoadDesign:
    """A highway with an on-ramp: a sine ramp into an acceleration lane that ends (index 0 of b>c)."""
    lanes = int(rng.integers(2, 4))
    width = LANE_WIDTH
    speed = float(rng.choice([25.0, 27.8]))
    ramp_speed = 22.0
    design = _design("merge", info={"lanes": lanes, "width": width, "speed_limit": speed})
    main = lambda i: LaneMeta(speed)  # noqa: E731
    pose = np.array([0.0, 0.0, 0.0])
    pose = _add_straight_block(design, "a", "b", pose, 260.0, lanes, width, main)
    accel_length = float(rng.uniform(150.0, 220.0))
    start_b = pose.copy()
    design.add(
        "b",
        "c",
        StraightLane(
            start_b[:2] - [0.0, width],
            start_b[:2] - [0.0, width] + [accel_length, 0.0],
            width=width,
            line_types=(_S, _C),
        ),
        LaneMeta(speed, forbidden=True),
    )
    for i in range(lanes):
        a = start_b[:2] + [0.0, i * width]
        design.add(
            "b",
            "c",
            StraightLane(a, a + [accel_length, 0.0], width=width, line_types=_line_types(i + 1, lanes + 1)),
            main(i),
        )
    pose = np.array([start_b[0] + accel_length, 0.0, 0.0])
    pose = _add_straight_block(design, "c", "d", pose, 450.0, lanes, width, main)
    _on_ramp(design, float(start_b[0]), width, ramp_speed)
    design.paths["ramp"] = [("r0", "r1", 0), ("r1", "b", 0), ("b", "c", 0)]
    for i in range(lanes):
        design.paths[f"lane{i}"] = [("a", "b", i), ("b", "c", i + 1), ("c", "d", i)]
    design.info["accel_length"] = accel_length
    return place(design, rng)


# ---- junctions ---------------------------------------------------------------------------


def _arm_frame(k: int) -> float:
    return k * np.pi / 2


def four_way(rng: np.random.Generator, *, crosswalks: bool = False) -> RoadDesign:
    """A signalised 4-way junction, one lane each way; groups 0 (arms 0, 2) and 1 (arms 1, 3)."""
    return _junction(rng, arms=(0, 1, 2, 3), signalised=True, crosswalks=crosswalks, family="intersection")


def t_junction(rng: np.random.Generator) -> RoadDesign:
    """An unsignalised T-junction: main road through arms 0 and 2, the stem (arm 3) yields."""
    return _junction(rng, arms=(0, 2, 3), signalised=False, crosswalks=False, family="t_junction")


def _junction(rng, *, arms, signalised, crosswalks, family) -> RoadDesign:
    w = LANE_WIDTH
    right_radius = w + 5.0
    d = right_radius + w / 2
    approach = 150.0
    stop_back = 5.5 if crosswalks else 1.0
    design = _design(family, signalised=signalised, info={"arms": arms, "D": d, "approach": approach, "width": w})
    for k in arms:
        rot = _arm_frame(k)
        group = (k % 2) if signalised else -1
        inc = design.add(
            f"o{k}",
            f"i{k}",
            StraightLane(_rotate([d + approach, w / 2], rot), _rotate([d, w / 2], rot), width=w, line_types=(_S, _C)),
            LaneMeta(URBAN_SPEED),
        )
        design.add(
            f"x{k}",
            f"e{k}",
            StraightLane(_rotate([d, -w / 2], rot), _rotate([d + approach, -w / 2], rot), width=w, line_types=(_N, _C)),
            LaneMeta(URBAN_SPEED),
        )
        if signalised:
            design.stop_lines.append((inc, approach - stop_back, group))
        if crosswalks:
            corners = np.array([[d + 1.0, -w - 0.5], [d + 4.5, -w - 0.5], [d + 4.5, w + 0.5], [d + 1.0, w + 0.5]])
            design.crosswalks.append(_rotate(corners, rot))
    for k in arms:
        _add_connectors(design, k, arms, d, w, signalised)
    return place(design, rng)


def _add_connectors(design: RoadDesign, k: int, arms, d: float, w: float, signalised: bool) -> None:
    rot = _arm_frame(k)
    main_road = {0, 2}
    stem = not signalised and k not in main_road
    group = (k % 2) if signalised else -1
    moves = {
        "straight": (
            (k + 2) % 4,
            StraightLane(_rotate([d, w / 2], rot), _rotate([-d, w / 2], rot), width=w, line_types=(_N, _N)),
            3,
            URBAN_SPEED,
        ),
        "right": (
            (k + 1) % 4,
            CircularLane(
                _rotate([d, d], rot),
                d - w / 2,
                rot - np.pi / 2,
                rot - np.pi,
                clockwise=False,
                width=w,
                line_types=(_N, _N),
            ),
            2,
            6.0,
        ),
        "left": (
            (k + 3) % 4,
            CircularLane(
                _rotate([d, -d], rot),
                d + w / 2,
                rot + np.pi / 2,
                rot + np.pi,
                clockwise=True,
                width=w,
                line_types=(_N, _N),
            ),
            1,
            7.0,
        ),
    }
    for move, (target, lane, rank, limit) in moves.items():
        if target not in arms:
            continue
        meta = LaneMeta(limit, is_intersection=True, light_group=group, junction="J", rank=0 if stem else rank)
        index = design.add(f"i{k}", f"x{target}", lane, meta)
        design.paths[f"{k}>{target}"] = [(f"o{k}", f"i{k}", 0), index, (f"x{target}", f"e{target}", 0)]
        design.info.setdefault("moves", {})[(k, target)] = move


def roundabout(rng: np.random.Generator) -> RoadDesign:
    """A single-lane roundabout with four arms; entries yield to the ring (counter-clockwise)."""
    radius = float(rng.uniform(20.0, 26.0))
    approach = 140.0
    design = _design("roundabout", info={"radius": radius, "approach": approach, "arms": (0, 1, 2, 3)})
    ring_angles = {k: _roundabout_arm(design, k, radius, approach) for k in range(4)}
    _roundabout_ring(design, ring_angles, radius)
    for k in range(4):
        for n_exit in (1, 2, 3):
            j = (k + n_exit) % 4
            path = [(f"a{k}", f"n{k}", 0), (f"n{k}", f"r{k}e", 0)]
            for m in range(n_exit):
                a = (k + m) % 4
                b = (k + m + 1) % 4
                path.append((f"r{a}e", f"r{b}x", 0))
                if m < n_exit - 1:
                    path.append((f"r{b}x", f"r{b}e", 0))
            path += [(f"r{j}x", f"m{j}", 0), (f"m{j}", f"z{j}", 0)]
            design.paths[f"{k}>{j}"] = path
    return place(design, rng)


_ROUNDABOUT_ARM_WIDTH = 4.0
_ROUNDABOUT_RING_WIDTH = 5.0  # single-lane rings are wider than their arms (room for the swept path)
_ROUNDABOUT_FILLET = 16.0


def _roundabout_arm(design: RoadDesign, k: int, radius: float, approach: float) -> tuple[float, float]:
    """Arm ``k``: approach, entry fillet, exit fillet and departure lanes; returns its (exit, entry) ring angles."""
    w, fillet = _ROUNDABOUT_ARM_WIDTH, _ROUNDABOUT_FILLET
    rot = _arm_frame(k)
    entry, exit_, _ = _fillets(radius, fillet, w / 2 + 0.75)
    t1 = _rotate(entry["line_point"], rot)
    design.add(
        f"a{k}",
        f"n{k}",
        StraightLane(t1 + _rotate([approach, 0.0], rot), t1, width=w, line_types=(_S, _C)),
        LaneMeta(URBAN_SPEED),
    )
    for (start, end), fillet_of, rank in (((f"n{k}", f"r{k}e"), entry, 0), ((f"r{k}x", f"m{k}"), exit_, 1)):
        design.add(
            start,
            end,
            CircularLane(
                _rotate(fillet_of["center"], rot),
                fillet,
                fillet_of["phase0"] + rot,
                fillet_of["phase1"] + rot,
                clockwise=False,
                width=w,
                line_types=(_N, _C),
            ),
            LaneMeta(7.0, is_intersection=True, junction="R", rank=rank),
        )
    t4 = _rotate(exit_["line_point"], rot)
    design.add(
        f"m{k}",
        f"z{k}",
        StraightLane(t4, t4 + _rotate([approach, 0.0], rot), width=w, line_types=(_N, _C)),
        LaneMeta(URBAN_SPEED),
    )
    return rot + exit_["ring_angle"], rot + entry["ring_angle"]


def _roundabout_ring(design: RoadDesign, ring_angles: dict[int, tuple[float, float]], radius: float) -> None:
    """The ring, clockwise in lane order: from each exit to the next entry, and on to the next exit."""
    width = _ROUNDABOUT_RING_WIDTH
    for k in range(4):
        x_angle, e_angle = ring_angles[k]
        next_x = ring_angles[(k + 1) % 4][0] + (2 * np.pi if k == 3 else 0.0)
        ring = LaneMeta(8.0, is_intersection=True, junction="R", rank=2)
        design.add(
            f"r{k}x",
            f"r{k}e",
            CircularLane([0.0, 0.0], radius, x_angle, e_angle, clockwise=True, width=width, line_types=(_C, _N)),
            ring,
        )
        design.add(
            f"r{k}e",
            f"r{(k + 1) % 4}x",
            CircularLane([0.0, 0.0], radius, e_angle, next_x, clockwise=True, width=width, line_types=(_C, _N)),
            dataclasses.replace(ring),
        )


def _fillets(radius: float, fillet: float, offset: float) -> tuple[dict, dict, float]:
    """Tangent arcs joining arm 0's lanes (at +-offset) to the ring, in the canonical frame."""
    along = float(np.sqrt((radius + fillet) ** 2 - (offset + fillet) ** 2))
    entry_center = np.array([along, offset + fillet])
    exit_center = np.array([along, -(offset + fillet)])
    entry_ring = entry_center * radius / (radius + fillet)
    exit_ring = exit_center * radius / (radius + fillet)
    entry = {
        "center": entry_center,
        "line_point": np.array([along, offset]),
        "ring_angle": float(np.arctan2(entry_ring[1], entry_ring[0])),
        "phase0": -np.pi / 2,
        "phase1": float(np.arctan2(entry_ring[1] - entry_center[1], entry_ring[0] - entry_center[0])),
    }
    exit_phase0 = float(np.arctan2(exit_ring[1] - exit_center[1], exit_ring[0] - exit_center[0]))
    exit_ = {
        "center": exit_center,
        "line_point": np.array([along, -offset]),
        "ring_angle": float(np.arctan2(exit_ring[1], exit_ring[0])),
        "phase0": exit_phase0 if exit_phase0 > np.pi / 2 else exit_phase0 + 2 * np.pi,
        "phase1": np.pi / 2,
    }
    return entry, exit_, along
