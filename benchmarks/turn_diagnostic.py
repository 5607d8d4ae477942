"""Why Metis under-steers turns: how many training starts turn, and how far a checkpoint turns at them.

Two measurements, both at the training builder's logged starts (every 0.5 s of a scene, from its
current time until 4 s before the log ends; ``metis_eval.training.data.start_steps``):

1. **The data** (``--census SUITE``, repeatable; reads the logs, renders nothing): the share of
   starts whose logged 4 s future turns (heading change over ``TURNING_RAD``), and the command
   each such start is given. A turn the model rarely sees, or sees under a command that does not
   name it, is one it learns to average away.
2. **The model** (``--checkpoint DIR``, repeatable; renders the front camera at each logged
   state and plans from it, as pseudo mode does, one plan per start without ensembling): the
   heading the plan reaches at 4 s against the log's, per command, as a *turn gain* (the mean
   planned heading change over the mean logged one, at turning starts: 1 turns as the expert
   does, below 1 under-steers) and the lateral error of the 4 s pose, given the lateral
   acceleration as logged, as the simulator reports it (0) or as the agent estimates it
   (``--lateral``, repeatable). The starts are split by
   how far the turn has progressed: ``entering`` (the logged turn in the next 4 s has not yet
   reached a quarter of its heading change in the first 1 s) and ``in the turn``.

Usage:
    python benchmarks/turn_diagnostic.py --suite navtest --num-scenes 100 \
        --census navtrain --census town-train --checkpoint agents/metis/default
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import datetime
import platform
import sys

import numpy as np

from metis_eval.training.data import PLAN_STRIDE, DataSpec, start_steps
from scenarios.commands import command_at
from scenarios.geometry import to_local, wrap_angle
from scenarios.suites import load_suite
from scenarios.types import STAGE_STEPS, Command

TURNING_RAD = 0.3  # logged heading change over the 4 s plan that makes a start a turning one
START_STRIDE = DataSpec().start_stride  # log steps between starts, as the training builder draws them


@dataclasses.dataclass(frozen=True)
class Start:
    """One logged start: its command, the logged 4 s future's heading change and final pose.

    Attributes:
        scene_id: The scene.
        step: Log step of the start.
        command: The command the environment gives there (``Command`` value).
        logged_dh: Logged heading change over the 4 s future in rad (positive: left).
        early_dh: Logged heading change over the first 1 s in rad.
        logged_end: (3,) the logged pose at 4 s in the start's ego frame (m, m, rad).
    """

    scene_id: str
    step: int
    command: int
    logged_dh: float
    early_dh: float
    logged_end: np.ndarray

    @property
    def turning(self) -> bool:
        return abs(self.logged_dh) > TURNING_RAD

    @property
    def phase(self) -> str:
        """``entering`` a turn that has barely begun, ``in the turn``, or ``straight``."""
        if not self.turning:
            return "straight"
        return "entering" if abs(self.early_dh) < 0.25 * abs(self.logged_dh) else "in the turn"


def scene_starts(scenario) -> list[Start]:
    """Every logged start of one scene."""
    log = scenario.ego.states
    starts = []
    for step in start_steps(scenario, START_STRIDE):
        future = log[step : step + STAGE_STEPS + 1]
        end = to_local(future[-1:, :3], log[step, :3])[0]
        command = int(command_at(scenario.roadmap, scenario.route, log[step, :2]))
        dh = float(wrap_angle(future[-1, 2] - future[0, 2]))
        early = float(wrap_angle(future[2 * PLAN_STRIDE, 2] - future[0, 2]))
        starts.append(Start(scenario.id, step, command, dh, early, end))
    return starts


def suite_starts(name: str, num_scenes: int | None, types: list[str] | None = None) -> tuple[list, list[Start]]:
    """(scenarios, starts) of the first ``num_scenes`` scenes of a generated suite (of ``types`` only, if given)."""
    suite = load_suite(name)
    ids = [sid for sid in suite.scene_ids if not types or suite.row(sid)["type"] in types]
    scenarios = [suite.load(sid) for sid in ids[: num_scenes or None]]
    return scenarios, [s for sc in scenarios for s in scene_starts(sc)]


def census_row(name: str, starts: list[Start]) -> str:
    """One markdown row: how many starts turn, and which command the turning ones are given."""
    turning = [s for s in starts if s.turning]
    named = sum(1 for s in turning if s.command == (Command.LEFT if s.logged_dh > 0 else Command.RIGHT))
    wrong = sum(1 for s in turning if s.command not in (Command.LEFT, Command.RIGHT, Command.STRAIGHT))
    straight_cmd = sum(1 for s in turning if s.command == Command.STRAIGHT)
    turn_cmd = [s for s in starts if s.command in (Command.LEFT, Command.RIGHT)]
    ahead = sum(1 for s in turn_cmd if not s.turning)
    return (
        f"| {name} | {len(starts)} | {len(turning) / max(len(starts), 1):.1%} | "
        f"{named / max(len(turning), 1):.1%} | {straight_cmd / max(len(turning), 1):.1%} | "
        f"{len(turn_cmd) / max(len(starts), 1):.1%} | {ahead / max(len(turn_cmd), 1):.1%} |"
        + ("" if not wrong else f" ({wrong} other)")
    )


CENSUS_HEADER = (
    "| suite | starts | turning (> 0.3 rad in 4 s) | turning, given that turn | turning, given straight "
    "| starts given a turn | of those, still straight for 4 s |\n|---|---|---|---|---|---|---|"
)


LATERAL = ("logged", "zero", "history")
"""The lateral acceleration the model is given at a logged start: the log's, 0 (what every
simulated state reports, as NAVSIM's simulator does), or the agent's estimate from the pose
history (``agents.metis.agent.turning_acceleration``)."""


def with_lateral(observation, lateral: str):
    """The observation with its ego status's lateral acceleration replaced as ``lateral`` says."""
    from agents.metis.agent import turning_acceleration

    status = observation.ego_status
    if lateral == "logged":
        return observation
    ay = 0.0 if lateral == "zero" else turning_acceleration(status.velocity, observation.history)
    status = dataclasses.replace(status, acceleration=np.array([status.acceleration[0], ay]))
    return dataclasses.replace(observation, ego_status=status)


def plans(checkpoint: str, scenarios, starts: list[Start], batch: int, lateral: str) -> np.ndarray:
    """(N, 3) planned pose at 4 s (ego frame) of each start, from the camera at its logged state."""
    from agents.metis.agent import MetisAgent
    from metis_eval.env import core
    from metis_eval.env.config import EnvConfig

    agent = MetisAgent(checkpoint=checkpoint, consistency=0.0, lateral_acceleration="state")
    config = EnvConfig()
    by_id = {sc.id: sc for sc in scenarios}
    sensors = {sc.id: core.Sensors(sc, config) for sc in scenarios}
    observations = []
    for s in starts:
        state = core.reset(by_id[s.scene_id], config, start=s.step)
        observations.append(with_lateral(core.observe(state, sensors[s.scene_id]), lateral))
    ends = []
    for i in range(0, len(observations), batch):
        ends += [plan.poses[-1] for plan in agent.act_batch(observations[i : i + batch])]
    return np.array(ends)


def gain_rows(label: str, starts: list[Start], ends: np.ndarray) -> list[str]:
    """Markdown rows per (command, phase): the turn gain and the 4 s lateral and heading errors."""
    groups = collections.defaultdict(list)
    for i, s in enumerate(starts):
        if s.turning:
            side = "left" if s.logged_dh > 0 else "right"
            groups[(f"{side} turn, command {Command(s.command).name.lower()}", s.phase)].append(i)
        else:
            groups[(f"no turn, command {Command(s.command).name.lower()}", "straight")].append(i)
    rows = []
    for (kind, phase), idx in sorted(groups.items()):
        logged = np.array([starts[i].logged_dh for i in idx])
        planned = ends[idx, 2]
        lateral = ends[idx, 1] - np.array([starts[i].logged_end[1] for i in idx])
        gain = f"{planned.mean() / logged.mean():.2f}" if abs(logged.mean()) > TURNING_RAD else ""
        rows.append(
            f"| {label} | {kind} | {phase} | {len(idx)} | {logged.mean():+.2f} | {planned.mean():+.2f} | "
            f"{gain} | {lateral.mean():+.2f} | {np.abs(lateral).mean():.2f} |"
        )
    return rows


GAIN_HEADER = (
    "| checkpoint | logged future | phase | starts | logged heading change at 4 s (rad) "
    "| planned (rad) | turn gain | lateral error at 4 s (m, + left) | abs. lateral error (m) |\n"
    "|---|---|---|---|---|---|---|---|---|"
)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="navtest", help="suite whose starts the checkpoints plan from")
    parser.add_argument("--num-scenes", type=int, default=100)
    parser.add_argument("--type", action="append", default=[], help="only scenes of this type (repeatable)")
    parser.add_argument("--census", action="append", default=[], help="training suite to count (repeatable)")
    parser.add_argument("--census-scenes", type=int, default=None, help="first scenes of each census suite")
    parser.add_argument("--checkpoint", action="append", default=[], help="checkpoint to plan with (repeatable)")
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument(
        "--lateral", action="append", choices=LATERAL, default=[], help="lateral acceleration given (repeatable)"
    )
    args = parser.parse_args(argv)
    print(f"# {platform.machine()}, {datetime.date.today()}, logged starts every {START_STRIDE / 10} s")
    scenarios, starts = suite_starts(args.suite, args.num_scenes, args.type)
    if not starts:
        raise SystemExit(f"{args.suite}: no scene with a logged start (types: {args.type or 'all'})")
    print("\n" + CENSUS_HEADER)
    print(census_row(f"{args.suite} (first {len(scenarios)})", starts))
    for name in args.census:
        print(census_row(name, suite_starts(name, args.census_scenes)[1]))
    if args.checkpoint:
        print(f"\n{args.suite}, first {len(scenarios)} scenes, {len(starts)} logged starts\n\n{GAIN_HEADER}")
        for checkpoint in args.checkpoint:
            for lateral in args.lateral or ["logged"]:
                ends = plans(checkpoint, scenarios, starts, args.batch, lateral)
                print("\n".join(gain_rows(f"{checkpoint}, a_y {lateral}", starts, ends)), flush=True)


if __name__ == "__main__":
    sys.exit(main())
