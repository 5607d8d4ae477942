"""Top-down renders of a recording: a GIF or MP4 animation, or a PNG summary (matplotlib).

Each frame shows the map, the route, the lights, the agents and the ego at one tick, the plan in
force (cyan) and its tracked 4 s (magenta), the driven path so far (closed loop), a legend of
those, the scores x 100 (as the CLI's tables print them) and the latest camera frame as an inset.
"""

from __future__ import annotations

import dataclasses
import io
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from metis_eval.recording.reader import Recording
from metrics.scoring import simulate_from
from scenarios.geometry import box_corners, rear_axle_to_center, to_world
from scenarios.logs import Tracks
from scenarios.plotting import AGENT_COLORS, AREA_COLORS, LIGHT_COLORS, WALKWAY_COLOR, YELLOW_LINE, draw_map
from scenarios.types import EGO, SIM_DT, AgentType, LightState

FORMATS = (".gif", ".mp4", ".png")
# the driven path is near-black: red would read as a red light
ROUTE_COLOR, DRIVEN_COLOR, TRACKED_COLOR, PLAN_COLOR, EGO_COLOR = "#2a9d8f", "#1b1b1b", "#d63aa8", "#12b5c9", "#f2d41c"
FIGSIZE, DPI = (9.0, 6.0), 90
# Figure fractions (left, bottom, width, height). The top-down view is square in inches
# (5.4 x 5.4 of 9 x 6) with a margin on every side, so its frame and title are never clipped.
MAP_RECT = (0.015, 0.02, 0.6, 0.9)
CAMERA_RECT = (0.64, 0.6, 0.35, 0.34)
SCORES_RECT = (0.64, 0.31, 0.35, 0.28)
LEGEND_ANCHOR = (0.64, 0.01, 0.35, 0.29)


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
        scores: The plan's sub-scores (fractions; pseudo: the frame's, closed loop: the step's).
        epdms: The frame's EPDMS (pseudo mode), None in closed loop.
    """

    step: int
    label: str
    ego: np.ndarray
    agents: Tracks
    plan: np.ndarray
    tracked: np.ndarray
    driven: np.ndarray
    scores: dict[str, float]
    epdms: float | None = None


@dataclasses.dataclass(frozen=True)
class Canvas:
    """The figure a render draws on, and its panels."""

    fig: Any
    ax: Any
    inset: Any
    text: Any


def ticks(recording: Recording) -> list[Tick]:
    """Frames to draw: every driven tick (closed loop) or every scored frame (pseudo), in time order."""
    out: list[Tick] = []
    if recording.mode == "pseudo":
        for f in recording.frames:
            tracked = simulate_from(f.ego, f.plan, logged_start=True)[:, :2]
            agents = recording.scenario.tracks.at(f.step)
            plan = to_world(f.plan, f.ego[:3])[:, :2]
            out.append(Tick(f.step, f.key, f.ego, agents, plan, tracked, f.ego[None, :2], f.subscores, f.epdms))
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

    out = Path(out)
    if out.suffix not in FORMATS:
        raise ValueError(f"{out}: expected a file ending in one of {FORMATS}, found {out.suffix!r}")
    frames = ticks(recording)
    if not frames:
        raise ValueError(f"{recording.path}: the recording holds no plans to draw")
    if out.suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise ValueError(f"{out}: writing .mp4 needs ffmpeg on PATH; write a .gif instead")
    images = _camera_frames(recording)
    canvas = new_canvas(recording)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".png":
        draw(canvas, recording, summary_tick(recording, frames), images, radius, summary=frames)
        canvas.fig.savefig(out)
    else:
        _animate(canvas, recording, frames, images, radius, out, fps, progress)
    plt.close(canvas.fig)
    return out


def _animate(canvas: Canvas, recording: Recording, frames, images, radius: float, out: Path, fps: int, progress):
    """Every tick as one frame of a GIF (shared palette) or an MP4 (ffmpeg)."""
    from matplotlib import animation

    def each_frame(grab: Callable[[], None]) -> None:
        for i, tick in enumerate(frames):
            draw(canvas, recording, tick, images, radius)
            grab()
            if progress is not None:
                progress(i + 1, len(frames))

    if out.suffix == ".gif":
        gif = GifFrames(canvas)
        each_frame(gif.grab)
        gif.save(out, fps)
        return
    writer = animation.FFMpegWriter(fps=fps)
    with writer.saving(canvas.fig, str(out), dpi=DPI):
        each_frame(writer.grab_frame)


class GifFrames:
    """GIF frames on one shared palette: every colour the drawing uses exactly, an adaptive rest.

    Pillow gives each frame its own median-cut palette, which drops colours few pixels have: on
    some frames a pedestrian, and its legend swatch, came out in the ego's yellow. The adaptive
    part is taken from a sample of all frames, so the camera inset keeps its colours too.

    Only the three panels are drawn for each frame, over the rest of the figure (the legend,
    the background) drawn once: the panels do not overlap the legend or one another, so a frame
    is the one a whole redraw gives, at about half the cost (the legend's text was a third of it).
    """

    SAMPLE = 8

    def __init__(self, canvas: Canvas) -> None:
        self.canvas = canvas
        self.frames: list = []
        self.background = None

    def _panels(self) -> tuple:
        return self.canvas.ax, self.canvas.inset, self.canvas.text

    def _draw_background(self) -> None:
        fig = self.canvas.fig
        for panel in self._panels():
            panel.set_visible(False)
        fig.canvas.draw()
        self.background = fig.canvas.copy_from_bbox(fig.bbox)
        for panel in self._panels():
            panel.set_visible(True)

    def grab(self) -> None:
        """Add the figure as it is drawn now."""
        from PIL import Image

        fig = self.canvas.fig
        if self.background is None:
            self._draw_background()
        fig.canvas.restore_region(self.background)
        for panel in self._panels():
            fig.draw_artist(panel)
        size = fig.canvas.get_width_height()
        self.frames.append(Image.frombuffer("RGBA", size, fig.canvas.buffer_rgba(), "raw", "RGBA", 0, 1).convert("RGB"))

    def save(self, out: Path, fps: int) -> None:
        """Write the frames as a looping GIF."""
        from PIL import Image

        sample = self.frames[:: max(1, len(self.frames) // self.SAMPLE)]
        width, height = sample[0].size
        mosaic = Image.new("RGB", (width, height * len(sample)))
        for i, frame in enumerate(sample):
            mosaic.paste(frame, (0, i * height))
        palette = _palette(mosaic)
        frames = [frame.quantize(palette=palette, dither=Image.Dither.NONE) for frame in self.frames]
        frames[0].save(out, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)


def _palette(image):
    """A 256-colour palette: the drawing's colours first, then the image's commonest others."""
    from PIL import Image, ImageColor

    colors = [EGO_COLOR, PLAN_COLOR, TRACKED_COLOR, DRIVEN_COLOR, ROUTE_COLOR, "#ffffff", "#000000"]
    colors += [*AGENT_COLORS.values(), *LIGHT_COLORS.values(), *AREA_COLORS.values(), WALKWAY_COLOR, YELLOW_LINE]
    exact = list(dict.fromkeys(ImageColor.getrgb(c)[:3] for c in colors))
    rest = image.quantize(colors=256 - len(exact), method=Image.Quantize.MEDIANCUT).getpalette() or []
    flat = [v for rgb in exact for v in rgb] + rest[: 3 * (256 - len(exact))]
    palette = Image.new("P", (1, 1))
    palette.putpalette(flat + [0] * (768 - len(flat)))
    return palette


def summary_tick(recording: Recording, frames: list[Tick]) -> Tick:
    """The tick a PNG shows: pseudo mode the t0 frame (``orig``), closed loop the last tick."""
    if recording.mode == "pseudo":
        return next((t for t in frames if t.label == "orig"), frames[0])
    return frames[-1]


def new_canvas(recording: Recording) -> Canvas:
    """A figure with the static parts drawn: map, route and the legend."""
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=FIGSIZE, dpi=DPI)
    ax = fig.add_axes(MAP_RECT)
    inset = fig.add_axes(CAMERA_RECT)
    text = fig.add_axes(SCORES_RECT)
    draw_map(ax, recording.scenario)
    route = recording.scenario.route.centerline
    ax.plot(route[:, 0], route[:, 1], color=ROUTE_COLOR, lw=1.2, alpha=0.5, zorder=2)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([]), ax.set_yticks([])
    inset.axis("off")
    text.axis("off")
    _legend(fig, recording)
    return Canvas(fig, ax, inset, text)


def legend_entries(recording: Recording) -> list[tuple[str, dict]]:
    """(label, style) of every line and colour a frame draws; the driven path only in closed loop."""
    plan = "plan (one-shot, 4 s)" if recording.mode == "pseudo" else "plan in force (4 s)"
    entries = [
        ("ego", {"patch": EGO_COLOR}),
        (plan, {"line": PLAN_COLOR, "marker": "o"}),
        ("plan as tracked", {"line": TRACKED_COLOR}),
    ]
    if recording.mode != "pseudo":
        entries.append(("driven so far", {"line": DRIVEN_COLOR}))
    entries.append(("route", {"line": ROUTE_COLOR, "alpha": 0.5}))
    for kind in (AgentType.VEHICLE, AgentType.PEDESTRIAN, AgentType.BICYCLE, AgentType.STATIC):
        entries.append((kind.name.lower(), {"patch": AGENT_COLORS[kind]}))
    for state in (LightState.GREEN, LightState.YELLOW, LightState.RED):
        entries.append((f"stop line, {state.name.lower()} light", {"line": LIGHT_COLORS[state], "lw": 3}))
    return entries


def _legend(fig, recording: Recording) -> None:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = []
    for label, style in legend_entries(recording):
        if "patch" in style:
            handles.append(Patch(facecolor=style["patch"], edgecolor="k", lw=0.5, label=label))
        else:
            line = {"color": style["line"], "lw": style.get("lw", 1.5), "alpha": style.get("alpha", 1.0)}
            handles.append(Line2D([], [], marker=style.get("marker"), ms=3, label=label, **line))
    fig.legend(
        handles=handles,
        loc="lower left",
        bbox_to_anchor=LEGEND_ANCHOR,
        mode="expand",
        ncol=2,
        fontsize=6.5,
        frameon=False,
    )


def _camera_frames(recording: Recording) -> list[tuple[int, np.ndarray]]:
    from PIL import Image

    return [(ns, np.asarray(Image.open(io.BytesIO(data)))) for ns, data in recording.images]


def draw(canvas: Canvas, recording: Recording, tick: Tick, images, radius: float, summary=None) -> None:
    """Draw one tick (or, with ``summary``, every driven path) over the canvas's static parts."""
    ax = canvas.ax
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
    ax.fill(box[:, 0], box[:, 1], color=EGO_COLOR, ec="k", lw=0.8, zorder=6, gid="dynamic")
    if recording.mode != "pseudo":
        for path in [s.driven for s in summary] if summary else [tick.driven]:
            ax.plot(path[:, 0], path[:, 1], color=DRIVEN_COLOR, lw=1.5, zorder=5, gid="dynamic")
    ax.plot(tick.tracked[:, 0], tick.tracked[:, 1], color=TRACKED_COLOR, lw=1.2, zorder=7, gid="dynamic")
    ax.plot(tick.plan[:, 0], tick.plan[:, 1], "o-", color=PLAN_COLOR, ms=2.5, lw=1.2, zorder=8, gid="dynamic")
    ax.set_xlim(tick.ego[0] - radius, tick.ego[0] + radius)
    ax.set_ylim(tick.ego[1] - radius, tick.ego[1] + radius)
    header = recording.header
    time_s = (tick.step - scenario.current_index) * SIM_DT
    ax.set_title(
        f"{header['scene_id']}  {header['agent']}  {header['mode']}  t={time_s:+.1f} s  [{tick.label}]", fontsize=8
    )
    _inset(canvas.inset, images, tick.step)
    _scores(canvas.text, recording, tick)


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
    """The latest camera frame at ``step``; its image is updated in place after the first (a clear costs more)."""
    shown = [img for ns, img in images if ns <= step * round(SIM_DT * 1e9)]
    if not shown:
        for image in list(inset.images):
            image.remove()
        inset.set_title("")
    elif inset.images:
        inset.images[0].set_data(shown[-1])
    else:
        inset.imshow(shown[-1])
        inset.set_title("front camera", fontsize=8)


def score_lines(recording: Recording, tick: Tick) -> list[str]:
    """The score panel's text, x 100 like the CLI's tables."""
    if recording.mode == "pseudo":
        lines = [f"frame {tick.label}, plan (one-shot), x100:"]
        if tick.epdms is not None:
            lines.append(f"  EPDMS {100 * tick.epdms:5.1f}")
    elif tick.scores:
        lines = [f"{tick.label}, this plan's step scores, x100:"]
    else:
        lines = [f"{tick.label}: step scores not recorded", "  (metis-eval score --step-scores)"]
    cells = [f"{k.upper():4s} {100 * v:5.1f}" for k, v in tick.scores.items()]
    lines += ["  " + "   ".join(cells[i : i + 2]) for i in range(0, len(cells), 2)]  # two a line: it fits
    result = recording.result
    if result is not None:
        lines.append(f"scene: {result['outcome']}  EPDMS {100 * result['epdms']:.1f}")
        lines += [f"  stage {s['stage']}: EPDMS {100 * s['epdms']:.1f}" for s in result["stages"]]
    return lines


def _scores(text, recording: Recording, tick: Tick) -> None:
    """The score panel, its text updated in place after the first."""
    lines = "\n".join(score_lines(recording, tick))
    if text.texts:
        text.texts[0].set_text(lines)
    else:
        text.text(0.02, 0.98, lines, va="top", family="monospace", fontsize=7)
