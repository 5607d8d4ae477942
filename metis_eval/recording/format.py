"""The rollout recording format: one MCAP per scene and mode.

=========================  ============================  ===============================================
topic                      schema                        content
=========================  ============================  ===============================================
/rollout/header            metis_eval.RolloutHeader      agent, options, checkpoint, scene, mode, config
/rollout/stage             metis_eval.RolloutStage       a closed-loop stage's start: ego, agents, history
/rollout/step              metis_eval.RolloutStep        a closed-loop plan, the ticks it drove, step scores
/rollout/frame             metis_eval.RolloutFrame       a pseudo-mode frame: its plan and one-shot scores
/rollout/result            metis_eval.RolloutResult      the scene's outcome, per-stage and final scores
/map                       foxglove.SceneUpdate          lanes, areas, route (once, persistent)
/scene                     foxglove.SceneUpdate          ego, agents, lights, plan (every tick)
/tf                        foxglove.FrameTransform       world -> ego (every tick)
/camera                    foxglove.CompressedImage      the front camera (JPEG, every N plans)
/camera/predicted          foxglove.CompressedImage      predicted future frames, tiled (when provided)
=========================  ============================  ===============================================

The scenario log itself rides along as the attachment ``scenario.mcap``, so a recording can be
replayed and re-scored from the file alone. Message times are scene time (log step x 0.1 s), so
the same rollout gives the same message bytes; only the header's ``started_at`` is wall clock.
"""

from __future__ import annotations

from scenarios.mcap_util import json_schema

FORMAT = "metis-eval/rollout"
FORMAT_VERSION = 1
PROFILE = "metis-eval-rollout"
SCENARIO_ATTACHMENT = "scenario.mcap"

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
            },
        ),
    ),
}

FOXGLOVE_TOPICS = {
    "/map": "foxglove.SceneUpdate",
    "/scene": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransform",
    "/camera": "foxglove.CompressedImage",
    "/camera/predicted": "foxglove.CompressedImage",
}
