"""NAVSIM's protocols as lists of frames to plan for (``orig``, ``prev``, ``s2/<k>``, ``s2/<k>/prev``)."""

from __future__ import annotations

import dataclasses

from scenarios.scenario import Scenario


@dataclasses.dataclass(frozen=True)
class FrameSpec:
    """A frame a two-stage scene needs a plan for.

    Attributes:
        key: ``orig``, ``prev``, ``s2/<k>`` or ``s2/<k>/prev``.
        scenario: The scene as the agent sees it at that frame (synthetic for stage 2).
        origin: The logged scene the frame was derived from (its content hash and the key name
            the frame); None: ``scenario`` itself.
    """

    key: str
    scenario: Scenario
    origin: Scenario | None = None

    @property
    def source(self) -> Scenario:
        """The scene whose content hash, with :attr:`key`, identifies the frame."""
        return self.scenario if self.origin is None else self.origin


PROTOCOLS = ("one-stage", "two-stage")
"""NAVSIM's pseudo-simulation protocols: ``run_pdm_score_one_stage.py`` and ``run_pdm_score.py``."""


def one_stage_frames(scenario: Scenario) -> list[FrameSpec]:
    """The frame at t0 and its EC companion at t0 - 0.5 s."""
    return [
        FrameSpec("orig", scenario, scenario),
        FrameSpec("prev", scenario.reanchored(scenario.current_index - 5), scenario),
    ]


def protocol_frames(scenario: Scenario, protocol: str) -> list[FrameSpec]:
    """The frames a protocol needs plans for.

    Raises:
        ValueError: For an unknown protocol.
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol: expected one of {PROTOCOLS}, found {protocol!r}")
    return one_stage_frames(scenario) if protocol == "one-stage" else two_stage_frames(scenario)


def two_stage_frames(scenario: Scenario) -> list[FrameSpec]:
    """Stage 1 at t0 and t0 - 0.5 s, then every stage-2 variant and its previous frame."""
    frames = one_stage_frames(scenario)
    for k in range(len(scenario.variants)):
        frames.append(FrameSpec(f"s2/{k}", scenario.stage2_scenario(k), scenario))
        frames.append(FrameSpec(f"s2/{k}/prev", scenario.stage2_scenario(k, previous=True), scenario))
    return frames
