"""Re-score a recording from what it holds: the embedded scenario and the recorded states.

First the agent identity: the header's agent, options and checkpoint must be the ones the
scene's result records. Closed loop: each stage's world is rebuilt from the recorded ego ticks,
agent snapshots and plans; every plan is re-tracked from where it was issued and must reproduce
the recorded ticks; each plan's one-shot sub-scores, each stage's scores and the scene's are
recomputed and compared with the recorded values exactly (JSON keeps floats exact). Pseudo mode
re-runs NAVSIM's two-stage scoring on the recorded plans.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from metis_eval.env import core
from metis_eval.env.config import EnvConfig
from metis_eval.recording.format import AGENT_IDENTITY
from metis_eval.recording.reader import Recording, StageStart, StepRecord
from metis_eval.rollout import RolloutOptions, StageResult, pseudo_result, score_terminated
from metrics.aggregate import closed_loop_scene
from metrics.scoring import ScoringOptions, StageScore, score_pseudo, simulate_from
from scenarios.kinematics import lqr_parameters
from scenarios.types import STAGE_STEPS


@dataclasses.dataclass(frozen=True)
class Rescored:
    """What re-scoring found.

    Attributes:
        differences: Every mismatch, in the order checked (empty: the recording is reproduced).
        epdms: The recomputed scene EPDMS (None if the scene did not score).
        pdms: The recomputed scene PDMS.
        checked: How many values were compared.
    """

    differences: tuple[str, ...]
    epdms: float | None
    pdms: float | None
    checked: int

    @property
    def ok(self) -> bool:
        """Whether everything matched."""
        return not self.differences


class _Compare:
    def __init__(self) -> None:
        self.differences: list[str] = []
        self.checked = 0

    def value(self, where: str, recorded: Any, recomputed: Any) -> None:
        self.checked += 1
        if not _same(recorded, recomputed):
            self.differences.append(f"{where}: recorded {recorded!r}, recomputed {recomputed!r}")

    def scores(self, where: str, recorded: dict[str, float], recomputed: dict[str, float]) -> None:
        for key in sorted(set(recorded) | set(recomputed)):
            self.value(f"{where}.{key}", recorded.get(key), None if key not in recomputed else float(recomputed[key]))

    def agree(self, where: str, header: Any, other: Any, what: str) -> None:
        """Two records of the same file that must say the same (no value is recomputed)."""
        self.checked += 1
        if not _same(header, other):
            self.differences.append(f"{where}: the header says {header!r}, {what} {other!r}")

    def array(self, where: str, recorded: np.ndarray, recomputed: np.ndarray) -> None:
        self.checked += 1
        if recorded.shape != recomputed.shape or not np.array_equal(recorded, recomputed):
            self.differences.append(f"{where}: recorded and recomputed arrays differ")


def _plain(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        return True
    return a == b


def rollout_options(recording: Recording) -> RolloutOptions:
    """The rollout options the recording was made with (what changes scores)."""
    header = recording.header
    return RolloutOptions(
        mode=recording.mode,
        traffic=header["traffic"],
        protocol=header["protocol"],
        human_filter=header["options"]["human_filter"],
        lqr=header["options"]["lqr"],
    )


def scoring_options(recording: Recording) -> ScoringOptions:
    """The scoring options the recorded rollout used."""
    return rollout_options(recording).scoring


def rescore(recording: Recording) -> Rescored:
    """Recompute every recorded score from the recording alone.

    Raises:
        ValueError: If the recording has no result (cut before the scene ended).
    """
    if recording.result is None:
        raise ValueError(f"{recording.path}: no recorded result (the file ends before the scene did)")
    compare = _Compare()
    _compare_identity(recording, compare)
    if recording.mode == "pseudo":
        epdms, pdms = _rescore_pseudo(recording, compare)
    else:
        epdms, pdms = _rescore_closed_loop(recording, compare)
    return Rescored(tuple(compare.differences), epdms, pdms, compare.checked)


def _compare_identity(recording: Recording, compare: _Compare) -> None:
    """The header's agent, options and checkpoint against the ones the scene's result records.

    Nothing re-scores who drove, so a header edited after the run (another agent's name, other
    options, another checkpoint) would otherwise pass; the result repeats them
    (:data:`~metis_eval.recording.format.AGENT_IDENTITY`), and a result without them (a file
    from before they were recorded) cannot vouch for the header, which is a difference too.
    """
    identity = recording.result.get("agent")
    if not isinstance(identity, dict):
        compare.checked += 1
        compare.differences.append(
            f"result.agent: expected the agent identity ({', '.join(AGENT_IDENTITY)}) the header is checked "
            f"against, found {identity!r}"
        )
        return
    for key in AGENT_IDENTITY:
        compare.agree(f"header.{key}", recording.header.get(key), identity.get(key), f"the result's agent.{key} says")


def _rescore_pseudo(recording: Recording, compare: _Compare) -> tuple[float | None, float | None]:
    result = recording.result
    if result["outcome"] != "scored":
        compare.value("result.epdms of an unscored scene", result["epdms"], 0.0)
        return None, None
    plans = {f.key: f.plan for f in recording.frames}
    options = rollout_options(recording)
    scored = score_pseudo(recording.scenario, plans, options.protocol, options.scoring)
    for frame in recording.frames:
        again = scored.frames[frame.key]
        compare.value(f"frame {frame.key} epdms", frame.epdms, float(again.epdms))
        compare.value(f"frame {frame.key} pdms", frame.pdms, float(again.pdms))
        compare.scores(f"frame {frame.key} subscores", frame.subscores, again.subscores)
    scene = pseudo_result(recording.scenario, options, scored, 0.0)
    _compare_result(compare, result, scene.epdms, scene.pdms, list(scene.stages))
    return scene.epdms, scene.pdms


def _rescore_closed_loop(recording: Recording, compare: _Compare) -> tuple[float | None, float | None]:
    options = scoring_options(recording)
    stage_scores: list[StageScore] = []
    previous_end: np.ndarray | None = None
    for stage in recording.stages:
        steps = [s for s in recording.steps if s.stage == stage.stage]
        if previous_end is not None:
            compare.array(f"stage {stage.stage} start ego", stage.ego, previous_end[-1])
            if stage.history is not None and len(previous_end) >= 16:
                compare.array(f"stage {stage.stage} history", stage.history, previous_end[-16:-2])
        state = _replay_stage(recording, stage, steps, compare)
        previous_end = state.executed
        if state.step >= state.start + STAGE_STEPS:
            stage_scores.append(core.score(state, options))
        elif state.done:
            stage_scores.append(score_terminated(state, options))
    result = recording.result
    if result["outcome"] != "scored":
        compare.value("result.epdms of an unscored scene", result["epdms"], 0.0)
        return None, None
    if len(stage_scores) != 2:
        compare.value("number of scored stages", 2, len(stage_scores))
        return None, None
    one, two = stage_scores
    stages = [StageResult(1, one.epdms, one.pdms, one.subscores), StageResult(2, two.epdms, two.pdms, two.subscores)]
    scene = closed_loop_scene(one.epdms, two.epdms)
    _compare_result(compare, result, scene, one.pdms, stages)
    return scene, one.pdms


def _env_config(data: dict[str, Any]) -> EnvConfig:
    return EnvConfig(
        mode=data["mode"],
        traffic=data["traffic"],
        lqr=data["lqr"],
        replan_steps=int(data["replan_steps"]),
        camera=None,
        bev=None,
        reward=data["reward"],
        terminate_on=tuple(data["terminate_on"]),
        events=bool(data["events"]),
    )


def _stage_state(recording: Recording, stage: StageStart, config: EnvConfig) -> core.SimState:
    """The ``SimState`` a recorded stage started from."""
    ego = np.zeros((STAGE_STEPS + 1, 11))
    valid = np.zeros(STAGE_STEPS + 1, dtype=bool)
    ego[0], valid[0] = stage.ego, True
    return core.SimState(
        recording.scenario,
        config,
        stage.start,
        stage.start,
        ego,
        valid,
        (stage.agents,),
        (),
        stage.history,
        None,
        stage.stage,
        recording.scenario.ego.states,
    )


def _replay_stage(recording: Recording, stage: StageStart, steps: list[StepRecord], compare: _Compare) -> core.SimState:
    """Rebuild a stage's ``SimState`` tick by tick, re-checking tracking and step scores."""
    state = _stage_state(recording, stage, _env_config(stage.config))
    for record in steps:
        state = _replay_step(state, record, compare)
    return state


def _advance(state: core.SimState, record: StepRecord) -> core.SimState:
    """The state after a recorded plan's driven ticks (ego and agents as recorded)."""
    ticks = len(record.ego)
    ego, valid = state.ego.copy(), state.ego_valid.copy()
    rows = slice(state.step - state.start + 1, state.step - state.start + 1 + ticks)
    ego[rows], valid[rows] = record.ego, True
    plan = core.PlanRecord(
        record.step, record.plan, record.issued_from, record.logged_start, record.plan_info, state.config.lqr
    )
    return dataclasses.replace(
        state,
        step=state.step + ticks,
        ego=ego,
        ego_valid=valid,
        agents=(*state.agents, *record.agents),
        plans=(*state.plans, plan),
    )


def _replay_step(state: core.SimState, record: StepRecord, compare: _Compare) -> core.SimState:
    where = f"stage {record.stage} plan at step {record.step}"
    compare.value(f"{where}: issue step", record.step, state.step)
    compare.array(f"{where}: issued_from", record.issued_from, state.ego_state)
    ticks = len(record.ego)
    params = lqr_parameters(state.config.lqr)
    tracked = simulate_from(
        record.issued_from, record.plan, logged_start=record.logged_start, steps=ticks, params=params
    )
    compare.array(f"{where}: driven ego ticks vs re-tracked plan", record.ego, tracked[1 : ticks + 1])
    after = _advance(state, record)
    reward, subscores = core.plan_reward(state, after, record.plan)
    compare.value(f"{where}: reward", record.reward, float(reward))
    compare.scores(f"{where}: subscores", record.subscores, subscores)
    if state.config.events:
        events = core.detect_events(after, since=state.step)
        for name in sorted(set(record.events) | set(events)):
            compare.value(f"{where}: event {name}", record.events.get(name), _plain(events.get(name)))
    ended = after.step >= after.start + STAGE_STEPS or _terminates(after, record)
    return dataclasses.replace(after, done=ended)


def step_scores(recording: Recording) -> list[dict[str, Any]]:
    """Every closed-loop plan's one-shot scores, computed from the recording (``replay --step-scores``).

    Each plan is scored as NAVSIM would score it from the state it was issued in: EPDMS and
    sub-scores against the log (log traffic) or the agents then moving at constant velocity.

    Raises:
        ValueError: For a pseudo-mode recording (its frames are scored one-shot already).
    """
    if recording.mode != "closed-loop":
        raise ValueError(f"{recording.path}: step scores are for closed-loop recordings; pseudo frames are scored")
    out = []
    for stage in recording.stages:
        config = dataclasses.replace(_env_config(stage.config), reward="epdms")
        state = _stage_state(recording, stage, config)
        for record in (s for s in recording.steps if s.stage == stage.stage):
            after = _advance(state, record)
            epdms, subscores = core.plan_reward(state, after, record.plan)
            out.append({"stage": stage.stage, "step": record.step, "epdms": float(epdms), "subscores": subscores})
            state = after
    return out


def _terminates(state: core.SimState, record: StepRecord) -> bool:
    return any(record.events.get(name) for name in state.config.terminate_on)


def _compare_result(
    compare: _Compare, result: dict[str, Any], epdms: float, pdms: float, stages: list[StageResult]
) -> None:
    compare.value("scene epdms", result["epdms"], float(epdms))
    compare.value("scene pdms", result["pdms"], float(pdms))
    recorded = {s["stage"]: s for s in result["stages"]}
    for stage in stages:
        row = recorded.get(stage.stage, {})
        compare.value(f"stage {stage.stage} epdms", row.get("epdms"), float(stage.epdms))
        compare.value(f"stage {stage.stage} pdms", row.get("pdms"), float(stage.pdms))
        compare.scores(f"stage {stage.stage} subscores", row.get("subscores", {}), stage.subscores)
