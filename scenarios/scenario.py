"""The scenario: one logged scene with its map, drive, traffic, lights, route and stage-2 starts."""

from __future__ import annotations

import dataclasses
import enum
import functools
import hashlib
import struct
import typing

import numpy as np

from scenarios.geometry import to_local, to_world
from scenarios.logs import EgoLog, Tracks, TrafficLights
from scenarios.roadmap import RoadMap
from scenarios.types import (
    SIM_DT,
    STATE_DIM,
    WALKING_TYPES,
    Command,
    ScenarioType,
    SceneKind,
)
from scenarios.validation import ValidationError, check_array, check_type, describe

INSTRUCTIONS = {
    Command.LEFT: "Turn left at the next junction.",
    Command.STRAIGHT: "Go straight.",
    Command.RIGHT: "Turn right at the next junction.",
    Command.UNKNOWN: "Follow the road.",
}
"""Instruction text per driving command. Built from the command only, never from the future."""


def instruction_for(command: Command | int) -> str:
    """The instruction given to an agent for a driving command."""
    return INSTRUCTIONS[Command(int(command))]


@dataclasses.dataclass(frozen=True, eq=False)
class Route:
    """The navigation route of the ego.

    Attributes:
        roadblock_ids: Ordered roadblocks of the route; their lanes are "on route" (DDC).
        lane_ids: Lane-level path from the starting lane that the centreline follows.
        centerline: (num_points, 2) float64 polyline in m (EP, LK and PDM-Closed use it).
    """

    roadblock_ids: tuple[str, ...]
    lane_ids: tuple[str, ...]
    centerline: np.ndarray

    def validate(self, roadmap: RoadMap | None = None) -> None:
        """Raise :class:`ValidationError` on a bad field or an id missing from ``roadmap``."""
        for name in ("roadblock_ids", "lane_ids"):
            check_type(f"Route.{name}", getattr(self, name), tuple)
            if not getattr(self, name):
                raise ValidationError(f"Route.{name}", "at least one id", "none")
        check_array("Route.centerline", self.centerline, np.float64, (None, 2))
        if self.centerline.shape[0] < 2:
            raise ValidationError("Route.centerline", "at least 2 points", f"{self.centerline.shape[0]}")
        if roadmap is None:
            return
        blocks = {lane.roadblock_id for lane in roadmap.lanes}
        for rb in self.roadblock_ids:
            if rb not in blocks:
                raise ValidationError("Route.roadblock_ids", "roadblocks of the map", repr(rb))
        for lane_id in self.lane_ids:
            if lane_id not in roadmap.lane_by_id:
                raise ValidationError("Route.lane_ids", "lanes of the map", repr(lane_id))


@dataclasses.dataclass(frozen=True, eq=False)
class Stage2Variant:
    """A synthetic follow-up start near where the expert is at the start of stage 2.

    The world (map, tracks, lights) is the parent's; only the ego start differs. The ego history
    before the start is the parent's history moved rigidly onto the perturbed start, so comfort
    metrics that read history see a consistent past.

    Attributes:
        id: Unique id, ``"<parent id>/s2-<k>"``.
        start_index: Parent step at which the synthetic scene starts (t = 4.0 s).
        ego_state: (11,) float64 perturbed rear-axle state at ``start_index``.
    """

    id: str
    start_index: int
    ego_state: np.ndarray

    def validate(self, num_steps: int | None = None) -> None:
        """Raise :class:`ValidationError` on a bad field."""
        check_type(f"Stage2Variant[{self.id}].id", self.id, str)
        check_type(f"Stage2Variant[{self.id}].start_index", self.start_index, int)
        if num_steps is not None and not 0 < self.start_index < num_steps:
            raise ValidationError(
                f"Stage2Variant[{self.id}].start_index", f"a step in (0, {num_steps})", describe(self.start_index)
            )
        check_array(f"Stage2Variant[{self.id}].ego_state", self.ego_state, np.float64, (STATE_DIM,))


@dataclasses.dataclass(frozen=True, eq=False)
class WalkTask:
    """The urban-navigation task of a walking scene: the ego is a person walking to a target.

    In a walking scene the ego log is the expert walker (its state's x, y and heading; the
    vehicle columns stay zero), the route's centreline is the path it planned (the route names
    no lanes), and the commands are all ``UNKNOWN``.

    Attributes:
        target: (2,) float64 metres, world frame: where the walker is asked to go.
    """

    target: np.ndarray

    def validate(self) -> None:
        """Raise :class:`ValidationError` on a bad field."""
        check_array("WalkTask.target", self.target, np.float64, (2,))


@dataclasses.dataclass(frozen=True, eq=False)
class Scenario:
    """One scene: map, expert drive, traffic, lights, route, commands and stage-2 variants.

    Attributes:
        id: Unique scene id.
        scenario_type: What the scene tests.
        family: Road family it was generated on (``straight_highway``, ``intersection``, ...).
        roadmap: The static road.
        ego: The expert drive, (num_steps, 11).
        tracks: Background objects, (num_agents, num_steps).
        lights: Traffic-light states, (num_groups, num_steps).
        route: The navigation route.
        commands: (num_steps,) int8 driving command per step (:class:`Command`), from the route.
        instruction: Text instruction for the command at ``current_index``.
        current_index: Step of the scene's current time t = 0 (2 s of history precede it).
        kind: Original log or synthetic stage-2 start.
        parent_id: The original scene of a synthetic one, else ``""``.
        seed: Generator seed that produced the scene.
        generator_version: Version of the generator (part of the suite manifest).
        variants: Stage-2 starts of an original scene.
        walk: The walking task of an urban-navigation scene (None for driving).
    """

    HASHED_WHEN_PRESENT: typing.ClassVar[tuple[str, ...]] = ("walk",)

    id: str
    scenario_type: ScenarioType
    family: str
    roadmap: RoadMap
    ego: EgoLog
    tracks: Tracks
    lights: TrafficLights
    route: Route
    commands: np.ndarray
    instruction: str
    current_index: int
    kind: SceneKind = SceneKind.ORIGINAL
    parent_id: str = ""
    seed: int = 0
    generator_version: str = ""
    variants: tuple[Stage2Variant, ...] = ()
    walk: WalkTask | None = None

    @property
    def num_steps(self) -> int:
        """Number of logged steps."""
        return self.ego.num_steps

    @property
    def timestamps(self) -> np.ndarray:
        """(num_steps,) float64 time of each step in s relative to the current time."""
        return (np.arange(self.num_steps) - self.current_index) * SIM_DT

    @property
    def dt(self) -> float:
        """The log's time step in s."""
        return SIM_DT

    def validate(self) -> None:
        """Check the whole scene; raise :class:`ValidationError` naming the first bad field."""
        for name in ("id", "family", "instruction", "parent_id", "generator_version"):
            check_type(f"Scenario.{name}", getattr(self, name), str)
        if not self.id:
            raise ValidationError("Scenario.id", "a non-empty id", "''")
        if not isinstance(self.scenario_type, ScenarioType):
            raise ValidationError(
                "Scenario.scenario_type", f"one of {[t.value for t in ScenarioType]}", describe(self.scenario_type)
            )
        if not isinstance(self.kind, SceneKind):
            raise ValidationError("Scenario.kind", f"one of {[k.value for k in SceneKind]}", describe(self.kind))
        for name, kind in (
            ("roadmap", RoadMap),
            ("ego", EgoLog),
            ("tracks", Tracks),
            ("lights", TrafficLights),
            ("route", Route),
        ):
            if not isinstance(getattr(self, name), kind):
                raise ValidationError(f"Scenario.{name}", kind.__name__, describe(getattr(self, name)))
        self.roadmap.validate()
        self.ego.validate()
        steps = self.ego.num_steps
        self.tracks.validate(steps)
        self.lights.validate(steps)
        self._validate_task()
        self._validate_scalars(steps)

    def _validate_task(self) -> None:
        """A driving scene's route names lanes of its map; a walking scene's names none."""
        if self.walk is None:
            if self.scenario_type in WALKING_TYPES:
                raise ValidationError("Scenario.walk", f"a WalkTask for a {self.scenario_type.value} scene", "None")
            self.route.validate(self.roadmap)
            return
        if not isinstance(self.walk, WalkTask):
            raise ValidationError("Scenario.walk", "WalkTask or None", describe(self.walk))
        if self.scenario_type not in WALKING_TYPES:
            raise ValidationError(
                "Scenario.scenario_type", "a walking type for a scene with a walk", self.scenario_type.value
            )
        self.walk.validate()
        if self.route.roadblock_ids or self.route.lane_ids:
            raise ValidationError("Scenario.route", "no lane ids in a walking scene", describe(self.route.lane_ids))
        check_array("Route.centerline", self.route.centerline, np.float64, (None, 2))

    def _validate_scalars(self, steps: int) -> None:
        check_array("Scenario.commands", self.commands, np.int8, (steps,))
        if np.any((self.commands < 0) | (self.commands > 3)):
            raise ValidationError("Scenario.commands", "values in [0, 3]", describe(self.commands))
        check_type("Scenario.current_index", self.current_index, int)
        check_type("Scenario.seed", self.seed, int)
        if not 0 <= self.current_index < steps:
            raise ValidationError("Scenario.current_index", f"a step in [0, {steps})", describe(self.current_index))
        if not self.ego.valid[self.current_index]:
            raise ValidationError("Scenario.ego.valid", "a valid ego state at current_index", "invalid")
        if (self.kind is SceneKind.SYNTHETIC) != bool(self.parent_id):
            raise ValidationError(
                "Scenario.parent_id", "a parent id exactly for synthetic scenes", describe(self.parent_id)
            )
        check_type("Scenario.variants", self.variants, tuple)
        for variant in self.variants:
            if not isinstance(variant, Stage2Variant):
                raise ValidationError("Scenario.variants[]", "Stage2Variant", describe(variant))
            variant.validate(steps)

    @functools.cached_property
    def content_hash(self) -> str:
        """Hex sha256 of every field: equal scenes hash equal in any process, on any run."""
        digest = hashlib.sha256()
        _hash_into(digest, self)
        return digest.hexdigest()

    @property
    def current_ego_state(self) -> np.ndarray:
        """(11,) rear-axle state at the current time."""
        return self.ego.states[self.current_index]

    @property
    def human_future_poses(self) -> np.ndarray | None:
        """(8, 3) logged ego poses at t = 0.5 .. 4.0 s in the current ego frame, or None if unknown."""
        idx = self.current_index + 5 * np.arange(1, 9)
        if idx[-1] >= self.num_steps or not np.all(self.ego.valid[idx]):
            return None
        return to_local(self.ego.states[idx, :3], self.current_ego_state[:3])

    def reanchored(self, current_index: int) -> Scenario:
        """The same log seen from another current step (e.g. the t - 0.5 s frame for EC).

        The history before ``current_index`` must be logged; the instruction follows the
        command at the new step. Variants are dropped: they belong to the original anchor.
        """
        if not 0 <= current_index < self.num_steps or not self.ego.valid[current_index]:
            raise ValueError(f"{self.id}: cannot re-anchor at step {current_index}: no valid ego state there")
        return dataclasses.replace(
            self,
            current_index=current_index,
            instruction=instruction_for(self.commands[current_index]),
            variants=(),
        )

    def stage2_scenario(self, variant: Stage2Variant | int, *, previous: bool = False) -> Scenario:
        """Materialise a stage-2 variant as a synthetic scenario.

        Args:
            variant: The variant or its index in ``variants``.
            previous: Return its companion 0.5 s earlier (NAVSIM's ``s2_prev``), whose history
                is the same rigidly moved parent history.

        Returns:
            A synthetic scenario with no logged ego future (``ego.valid`` false after the start).
        """
        if isinstance(variant, int):
            variant = self.variants[variant]
        start = variant.start_index
        anchor = self.ego.states[start, :3]
        states = np.zeros_like(self.ego.states)
        valid = np.zeros_like(self.ego.valid)
        history = self.ego.states[: start + 1].copy()
        local = to_local(history[:, :3], anchor)
        history[:, :3] = to_world(local, variant.ego_state[:3])
        history[-1] = variant.ego_state
        states[: start + 1] = history
        valid[: start + 1] = True
        current = start - 5 if previous else start
        suffix = "/prev" if previous else ""
        states[current + 1 :] = 0.0
        valid[current + 1 :] = False
        return dataclasses.replace(
            self,
            id=variant.id + suffix,
            ego=EgoLog(states=states, valid=valid),
            current_index=current,
            instruction=instruction_for(self.commands[current]),
            kind=SceneKind.SYNTHETIC,
            parent_id=self.id,
            variants=(),
        )


def _hash_into(digest: hashlib._Hash, value: object) -> None:
    """Feed a canonical, type-tagged encoding of ``value`` into ``digest``."""
    if dataclasses.is_dataclass(value):
        digest.update(b"D" + type(value).__name__.encode())
        optional = getattr(value, "HASHED_WHEN_PRESENT", ())
        for field in dataclasses.fields(value):
            if field.name in optional and not getattr(value, field.name):
                continue  # a field added later leaves the hashes of scenes without it unchanged
            digest.update(b"F" + field.name.encode())
            _hash_into(digest, getattr(value, field.name))
    elif isinstance(value, np.ndarray):
        array = np.ascontiguousarray(value)
        digest.update(b"A" + array.dtype.str.encode() + repr(array.shape).encode())
        digest.update(array.astype(array.dtype.newbyteorder("<"), copy=False).tobytes())
    elif isinstance(value, tuple | list):
        digest.update(b"T" + struct.pack("<q", len(value)))
        for item in value:
            _hash_into(digest, item)
    elif isinstance(value, enum.Enum):
        digest.update(b"E" + type(value).__name__.encode() + repr(value.value).encode())
    elif isinstance(value, bool):
        digest.update(b"B1" if value else b"B0")
    elif isinstance(value, int):
        digest.update(b"I" + str(value).encode())
    elif isinstance(value, float):
        digest.update(b"R" + struct.pack("<d", value))
    elif isinstance(value, str):
        raw = value.encode()
        digest.update(b"S" + struct.pack("<q", len(raw)) + raw)
    else:
        raise TypeError(f"cannot hash a {type(value).__name__} inside a scenario")
