"""Rollout recordings: an MCAP per scene and mode, a typed reader, exact re-scoring, rendering."""

from metis_eval.recording.reader import FrameRecord, Recording, StageStart, StepRecord, read_recording
from metis_eval.recording.recorder import McapRecorder, recording_path
from metis_eval.recording.rescore import Rescored, rescore, step_scores

__all__ = [
    "FrameRecord",
    "McapRecorder",
    "Recording",
    "Rescored",
    "StageStart",
    "StepRecord",
    "read_recording",
    "recording_path",
    "rescore",
    "step_scores",
]
