"""The rollout recording format: one MCAP per scene and mode.

=========================  ============================  ===============================================
topic                      schema                        content
=========================  ============================  ===============================================
/rollout/header            metis_eval.RolloutHeader      agent, options, checkpoint, scene, mode, config
/rollout/stage             metis_eval.RolloutStage       a closed-loop stage's start: ego, agents, history
/rollout/step              metis_eval.RolloutStep        a closed-loop plan, the ticks it drove, step scores
/rollout/frame             metis_eval.RolloutFrame       a pseudo-mode frame: its plan and one-shot scores
/rollout/result            metis_eval.RolloutResult      outcome, per-stage and final scores, the agent
/map                       foxglove.SceneUpdate          lanes, areas, route (once, persistent)
/scene                     foxglove.SceneUpdate          ego, agents, lights, plan (every 0.1 s slot)
/tf                        foxglove.FrameTransform       world -> ego (history and every tick; pseudo: a frame each)
/tf/scene                  foxglove.FrameTransform       scene -> world (once, at log time 0)
/camera                    foxglove.CompressedImage      the front camera (JPEG, every N plans)
/camera/predicted          foxglove.CompressedImage      predicted future frames, tiled (when provided)
=========================  ============================  ===============================================

The scenario log itself rides along as the attachment ``scenario.mcap``, so a recording can be
replayed and re-scored from the file alone.

Time base: log time is the scenario log's own clock, log step x 0.1 s, so log time 0 is the
log's first step and the scene's t0 (its ``current_index``, step 20 on ``mini``) is at 2.0 s; a
recording and its embedded scenario log line up when opened together. A viewer showing wall
dates shows 1970-01-01 plus that offset. The same rollout gives the same message bytes; only the
header's ``started_at`` and the result's ``wall_s`` are wall clock.

Frames (presentation only; the JSON channels keep world coordinates): the Foxglove entities on
``/map`` and ``/scene`` are drawn in the ``scene`` frame, whose origin is the ego's logged
position at t0 and whose axes are parallel to ``world``'s. ``scene`` is the root of the frame
tree (``/tf/scene`` hangs ``world`` below it), so a viewer that picks the root by default opens
on the scene instead of hundreds of metres away from it. Pseudo-mode stage-2 variants each get
their own ego frame, ``ego/s2/<k>``, because the five of them share timestamps.

Scene content: ``/scene`` has an update at every 0.1 s slot from log time 0, so a viewer's
timeline has no gaps and a seek never depends on an old update's lifetime. Before the rollout's
first plan (the log's history before t0) it shows the log: the logged ego, agents and lights,
with a ``/tf`` each step. Closed loop then shows every driven tick; its entities never expire
(the next tick replaces them), so the last tick stays up to the end. Pseudo mode shows each
frame step's update (every frame of that step, the agents and lights they were planned from)
again at every slot until the next frame step, the last one up to the scenario's last step;
those entities live one slot, the very last forever.

Write order: every channel is written in log-time order and chunks do not overlap in time.
Pseudo-mode frames are published only after the scene is scored, so the recorder keeps them
until the scene ends and writes them sorted by log step (protocol order within one step), one
chunk per frame step and the slots it holds.

Channels are declared when their first message is written (:class:`scenarios.mcap_util.LazyChannels`):
a pseudo-mode file has no ``/rollout/stage`` or ``/rollout/step``, a closed-loop one no
``/rollout/frame``, a file without camera frames no ``/camera``, and ``/camera/predicted`` is there
only when the agent attached predicted frames (Metis with video). Every file carries the CRC of
its data section (and of every chunk).

Version: ``FORMAT_VERSION`` covers what readers and re-scoring read (the ``/rollout/*``
channels and the attachment). Frames, lifetimes, slots, write order and which channels are
declared changed without a bump: they are Foxglove presentation or container layout, and files
of every layout read the same (a reader finds an absent channel empty).

Who drove: ``/rollout/result`` repeats the header's agent identity (``AGENT_IDENTITY``: the
agent's name, its options, its checkpoint's sha256) as its ``agent`` object, so a header edited
after the run disagrees with the result and ``replay --rescore`` names the field. The field is
optional to the reader (files from before it read as they did) but not to re-scoring, which
cannot say who drove a file without it.
"""

from __future__ import annotations

from scenarios.foxglove import SCENE_FRAME as SCENE_FRAME  # re-exported: recordings draw in it
from scenarios.mcap_util import json_schema

AGENT_IDENTITY = ("agent", "agent_options", "checkpoint_sha256")
"""The header's fields that say who drove: ``/rollout/result``'s ``agent`` repeats them, and
``replay --rescore`` fails naming any of them on which the two records disagree."""

FORMAT = "metis-eval/rollout"
FORMAT_VERSION = 1
PROFILE = "metis-eval-rollout"
SCENARIO_ATTACHMENT = "scenario.mcap"
TIME_BASE = "log step x 0.1 s: log time 0 is the scenario log's first step (the embedded scenario.mcap's clock)"

_NUM = {"type": "number"}
_NUMS = {"type": "array", "items": _NUM}
_MATRIX = {"type": "array", "items": _NUMS}
_OBJ = {"type": "object"}
_STR = {"type": "string"}
_INT = {"type": "integer"}

SCHEMAS: dict[str, tuple[str, bytes]] = {
    "/rollout/header": (
        "metis_eval.RolloutHeader",
        json_schema(
            "RolloutHeader",
            {
                "format": _STR,
                "format_version": _INT,
                "evaluator_version": _STR,
                "scene_id": _STR,
                "scenario_type": _STR,
                "content_hash": _STR,
                "suite": _STR,
                "mode": _STR,
                "traffic": _STR,
                "protocol": _STR,
                "agent": _STR,
                "agent_options": _OBJ,
                "checkpoint_sha256": _STR,
                "options": _OBJ,
                "started_at": _STR,
            },
        ),
    ),
    "/rollout/stage": (
        "metis_eval.RolloutStage",
        json_schema(
            "RolloutStage",
            {"stage": _INT, "start": _INT, "config": _OBJ, "ego": _NUMS, "agents": _OBJ, "history": {}},
        ),
    ),
    "/rollout/step": (
        "metis_eval.RolloutStep",
        json_schema(
            "RolloutStep",
            {
                "stage": _INT,
                "step": _INT,
                "plan": _MATRIX,
                "plan_info": _OBJ,
                "issued_from": _NUMS,
                "logged_start": {"type": "boolean"},
                "ego": _MATRIX,
                "agents": {"type": "array", "items": _OBJ},
                "reward": _NUM,
                "subscores": _OBJ,
                "events": _OBJ,
                "observation": _OBJ,
            },
        ),
    ),
    "/rollout/frame": (
        "metis_eval.RolloutFrame",
        json_schema(
            "RolloutFrame",
            {
                "key": _STR,
                "stage": _INT,
                "step": _INT,
                "plan": _MATRIX,
                "plan_info": _OBJ,
                "ego": _NUMS,
                "epdms": _NUM,
                "pdms": _NUM,
                "subscores": _OBJ,
                "observation": _OBJ,
            },
        ),
    ),
    "/rollout/result": (
        "metis_eval.RolloutResult",
        json_schema(
            "RolloutResult",
            {
                "outcome": _STR,
                "error": _STR,
                "epdms": _NUM,
                "pdms": _NUM,
                "subscores": _OBJ,
                "stages": {"type": "array", "items": _OBJ},
                "wall_s": _NUM,
                "agent": _OBJ,
            },
            # "agent" is not required: a file recorded before it was added still reads (and
            # fails --rescore's identity check, which names the missing field)
            required=["outcome", "error", "epdms", "pdms", "subscores", "stages", "wall_s"],
        ),
    ),
}

FOXGLOVE_TOPICS = {
    "/map": "foxglove.SceneUpdate",
    "/scene": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransform",
    "/tf/scene": "foxglove.FrameTransform",
    "/camera": "foxglove.CompressedImage",
    "/camera/predicted": "foxglove.CompressedImage",
}
