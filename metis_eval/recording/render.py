"""Top-down renders of a recording: a GIF or MP4 animation, or a PNG summary (matplotlib).

Each frame shows the map, the route, the lights, the agents and the ego at one tick, the plan in
force (cyan) and its tracked 4 s (magenta), the driven path so far, the step's sub-scores and
the latest camera frame as an inset.
"""

from __future__ import annotations

import dataclasses
import io
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from metis_eval.recording.reader import Recording
from metrics.scoring import simulate_from
from scenarios.geometry import box_corners, rear_axle_to_center, to_world
from scenarios.logs import Tracks
from scenarios.plotting import AGENT_COLORS, LIGHT_COLORS, draw_map
from scenarios.types import EGO, SIM_DT, AgentType

FORMATS = (".gif", ".mp4", ".png")


@dataclasses.dataclass(frozen=True)
class Tick:
    """What one rendered frame shows.

    Attributes:
        step: Log step.
        label: Stage or frame key.
        ego: (11,) ego state.
        agents: Agents at the tick.
        plan: (8, 2) the plan in force, world frame.
        tracked: (41, 2) the plan as tracked, world frame.
        driven: (n, 2) the ego path so far.
        scores: The plan's sub-scores.
    """

    step: int
    label: str
    ego: np.ndarray
    agents: Tracks
    plan: np.ndarray
    tracked: np.ndarray
    driven: np.ndarray
    scores: dict[str, float]


def ticks(recording: Recording) -> list[Tick]:
    """Frames to draw: every driven tick (closed loop) or every scored frame (pseudo)."""
    out: list[Tick] = []
    if recording.mode == "pseudo":
        for f in recording.frames:
            tracked = simulate_from(f.ego, f.plan, logged_start=True)[:, :2]
            agents = recording.scenario.tracks.at(f.step)
            plan = to_world(f.plan, f.ego[:3])[:, :2]
            out.append(Tick(f.step, f.key, f.ego, agents, plan, tracked, f.ego[None, :2], f.subscores))
        return out
    driven = [s.ego[None, :2] for s in recording.stages[:1]]
    for s in recording.steps:
        plan = to_world(s.plan, s.issued_from[:3])[:, :2]
        tracked = simulate_from(s.issued_from, s.plan, logged_start=s.logged_start)[:, :2]
        for k, (ego, agents) in enumerate(zip(s.ego, s.agents, strict=True)):
            driven.append(ego[None, :2])
            path = np.concatenate(driven)
            out.append(Tick(s.step + k + 1, f"stage {s.stage}", ego, agents, plan, tracked, path, s.subscores))
    return out


def render(
    recording: Recording,
    out: str | os.PathLike,
    *,
    radius: float = 45.0,
    fps: int = 10,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Render ``recording`` to ``out`` (``.gif``, ``.mp4`` or ``.png``).

    Args:
        radius: Half-width of the view around the ego in m.
        fps: Animation frame rate (10 plays closed loop in real time).
        progress: Called with (frames done, total) after each frame.

    Raises:
        ValueError: For an unknown suffix, a recording with nothing to draw, or ``.mp4``
            without ffmpeg.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    out = Path(out)
    if out.suffix not in FORMATS:
        raise ValueError(f"{out}: expected a file ending in one of {FORMATS}, found {out.suffix!r}")
    frames = ticks(recording)
    if not frames:
        raise ValueError(f"{recording.path}: the recording holds no plans to draw")
    if out.suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise ValueError(f"{out}: writing .mp4 needs ffmpeg on PATH; write a .gif instead")
    images = _camera_frames(recording)
    fig = plt.figure(figsize=(9, 6), dpi=90)
    ax = fig.add_axes((0.0, 0.0, 0.66, 0.92))
    inset = fig.add_axes((0.67, 0.45, 0.32, 0.48))
    text = fig.add_axes((0.67, 0.0, 0.32, 0.44))
    draw_map(ax, recording.scenario)
    route = recording.scenario.route.centerline
    ax.plot(route[:, 0], route[:, 1], color="#2a9d8f", lw=1.2, alpha=0.5, zorder=2)
    ax.set_aspect("equal")
    ax.set_xticks([]), ax.set_yticks([])
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".png":
        # pseudo mode: the t0 plan; closed loop: the last tick with the whole driven path
        shown = frames[0] if recording.mode == "pseudo" else frames[-1]
        _draw(fig, ax, inset, text, recording, shown, images, radius, summary=frames)
        fig.savefig(out)
    else:
        writer = animation.PillowWriter(fps=fps) if out.suffix == ".gif" else animation.FFMpegWriter(fps=fps)
        with writer.saving(fig, str(out), dpi=90):
            for i, tick in enumerate(frames):
                _draw(fig, ax, inset, text, recording, tick, images, radius)
                writer.grab_frame()
                if progress is not None:
                    progress(i + 1, len(frames))
    plt.close(fig)
    return out


def _camera_frames(recording: Recording) -> list[tuple[int, np.ndarray]]:
    from PIL import Image

    return [(ns, np.asarray(Image.open(io.BytesIO(data)))) for ns, data in recording.images]


def _draw(fig, ax, inset, text, recording: Recording, tick: Tick, images, radius: float, summary=None) -> None:
    for artist in [a for a in [*ax.patches, *ax.lines] if a.get_gid() == "dynamic"]:
        artist.remove()
    scenario = recording.scenario
    step = min(tick.step, scenario.num_steps - 1)
    for line in scenario.roadmap.stop_lines:
        color = LIGHT_COLORS[scenario.lights.state_of(line.light_group, step)]
        ax.plot(line.points[:, 0], line.points[:, 1], color=color, lw=3, zorder=3, gid="dynamic")
    _boxes(ax, scenario.tracks, tick.agents)
    center = rear_axle_to_center(tick.ego, EGO.rear_axle_to_center)
    box = box_corners(center[0], center[1], tick.ego[2], EGO.length, EGO.width)
    ax.fill(box[:, 0], box[:, 1], color="#f2d41c", ec="k", lw=0.8, zorder=6, gid="dynamic")
    paths = [s.driven for s in summary] if summary else [tick.driven]
    for path in paths:
        ax.plot(path[:, 0], path[:, 1], color="#d62828", lw=1.5, zorder=5, gid="dynamic")
    ax.plot(tick.tracked[:, 0], tick.tracked[:, 1], color="#d63aa8", lw=1.2, zorder=7, gid="dynamic")
    ax.plot(tick.plan[:, 0], tick.plan[:, 1], "o-", color="#12b5c9", ms=2.5, lw=1.2, zorder=8, gid="dynamic")
    ax.set_xlim(tick.ego[0] - radius, tick.ego[0] + radius)
    ax.set_ylim(tick.ego[1] - radius, tick.ego[1] + radius)
    header = recording.header
    time_s = (tick.step - scenario.current_index) * SIM_DT
    ax.set_title(
        f"{header['scene_id']}  {header['agent']}  {header['mode']}  t={time_s:+.1f} s  [{tick.label}]", fontsize=8
    )
    _inset(inset, images, tick.step)
    _scores(text, recording, tick)


def _boxes(ax, tracks, agents: Tracks) -> None:
    rows = np.flatnonzero(agents.valid[:, 0])
    now = agents.x[rows, 0], agents.y[rows, 0], agents.heading[rows, 0]
    corners = box_corners(*now, tracks.length[rows], tracks.width[rows])
    for row, box in zip(rows, corners, strict=True):
        ax.fill(
            box[:, 0],
            box[:, 1],
            color=AGENT_COLORS[AgentType(int(tracks.agent_type[row]))],
            zorder=4,
            alpha=0.9,
            gid="dynamic",
        )


def _inset(inset, images, step: int) -> None:
    inset.clear()
    inset.axis("off")
    shown = [img for ns, img in images if ns <= step * round(SIM_DT * 1e9)]
    if shown:
        inset.imshow(shown[-1])
        inset.set_title("front camera", fontsize=8)


def _scores(text, recording: Recording, tick: Tick) -> None:
    text.clear()
    text.axis("off")
    lines = ["plan (one-shot):"] + [f"  {k:4s} {v:.2f}" for k, v in tick.scores.items()]
    result = recording.result
    if result is not None:
        lines.append(f"scene: {result['outcome']}  EPDMS {result['epdms']:.3f}")
        lines += [f"  stage {s['stage']}: EPDMS {s['epdms']:.3f}" for s in result["stages"]]
    text.text(0.02, 0.98, "\n".join(lines), va="top", family="monospace", fontsize=7)
