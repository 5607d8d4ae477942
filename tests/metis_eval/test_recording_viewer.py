"""Recordings as a viewer sees them: write order, entity lifetimes, frames, and the rendered GIF.

One pseudo and one closed-loop recording of a mini scene, made by the real recorder through
``run_scenes``, read back with the ``mcap`` reader (file order and chunk indexes), not ours.
"""

from __future__ import annotations

import itertools
import re
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from PIL import Image, ImageColor

from agents import make_agent
from metis_eval.recording import McapRecorder, read_recording, rescore
from metis_eval.recording import render as render_module
from metis_eval.rollout import RolloutOptions, run_scenes
from scenarios.suites import load_suite
from scenarios.types import EGO

SCENE = "mini-00003-cut_in"
MODES = ("pseudo", "closed-loop")
NEAR_M = 50.0


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> dict[str, Path]:
    scene = load_suite("mini").load(SCENE)
    out = {}
    for mode in MODES:
        recorder = McapRecorder(tmp_path_factory.mktemp(mode), suite="mini")
        options = RolloutOptions(mode=mode, step_scores=mode == "closed-loop")
        (result,) = run_scenes(make_agent("constant_velocity"), [scene], options, [recorder])
        assert result.scored, result.error
        out[mode] = recorder.paths[0]
    return out


def file_order(path: Path) -> list[tuple[str, str, int, bytes]]:
    """(topic, schema name, log time, data) of every message, in the order the file holds them."""
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    out = []
    with path.open("rb") as f:
        for record in StreamReader(f).records:
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
            elif isinstance(record, Message):
                topic, schema = channels[record.channel_id]
                out.append((topic, schema, record.log_time, record.data))
    return out


def backward_steps(messages) -> dict[str, int]:
    """Per topic, how often a message's log time is below the one before it on that topic."""
    last: dict[str, int] = {}
    steps: dict[str, int] = defaultdict(int)
    for topic, _, ns, _ in messages:
        if ns < last.get(topic, 0):
            steps[topic] += 1
        last[topic] = ns
    return dict(steps)


def of_schema(messages, name: str, cls):
    return [(topic, ns, cls.FromString(data)) for topic, schema, ns, data in messages if schema == name]


def test_every_channel_is_in_log_time_order_and_chunks_do_not_overlap(recordings):
    for mode, path in recordings.items():
        assert backward_steps(file_order(path)) == {}, mode
        with path.open("rb") as f:
            chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
        assert len(chunks) > 3, mode
        for before, after in itertools.pairwise(chunks):
            # touching is fine (a plan's issue step is the previous plan's last tick), overlapping is not
            assert after.message_start_time >= before.message_end_time, (mode, before, after)


def test_scene_entities_stay_visible_until_the_next_update(recordings):
    for mode, path in recordings.items():
        messages = file_order(path)
        end = max(ns for _, _, ns, _ in messages)
        for topic in ("/map", "/scene"):
            updates = [(ns, u) for t, ns, u in of_schema(messages, "foxglove.SceneUpdate", SceneUpdate) if t == topic]
            assert updates, (mode, topic)
            for (ns, update), after in zip(updates, [*[n for n, _ in updates[1:]], end], strict=True):
                for entity in update.entities:
                    assert entity.timestamp.ToNanoseconds() == ns, (mode, topic, entity.id)
                    lifetime = entity.lifetime.ToNanoseconds()
                    assert lifetime == 0 or ns + lifetime >= after, (mode, topic, entity.id, ns, lifetime, after)
        scene = [ns for t, ns, _ in of_schema(messages, "foxglove.SceneUpdate", SceneUpdate) if t == "/scene"]
        if mode == "pseudo":  # the scene shows at every slot from the log's first step to its last
            assert scene == [k * 10**8 for k in range(121)]


def test_no_frame_gets_two_transforms_at_one_time(recordings):
    for mode, path in recordings.items():
        seen: dict[tuple[int, str], set] = defaultdict(set)
        for _, ns, tf in of_schema(file_order(path), "foxglove.FrameTransform", FrameTransform):
            t, r = tf.translation, tf.rotation
            seen[(ns, tf.child_frame_id)].add((tf.parent_frame_id, t.x, t.y, t.z, r.x, r.y, r.z, r.w))
        assert seen, mode
        assert {k: v for k, v in seen.items() if len(v) > 1} == {}, mode
    children = {child for _, child in seen}
    assert "ego" in children


def test_pseudo_stage_two_variants_have_a_frame_each(recordings):
    transforms = of_schema(file_order(recordings["pseudo"]), "foxglove.FrameTransform", FrameTransform)
    variants = {tf.child_frame_id for t, ns, tf in transforms if t == "/tf" and ns == 60 * 10**8}
    assert variants == {f"ego/s2/{k}" for k in range(5)}


def test_the_foxglove_frame_puts_the_ego_near_its_origin(recordings):
    for mode, path in recordings.items():
        messages = file_order(path)
        updates = of_schema(messages, "foxglove.SceneUpdate", SceneUpdate)
        frames = {e.frame_id for _, _, u in updates for e in u.entities}
        assert frames == {"scene"}, mode
        first = next(u for t, _, u in updates if t == "/scene")
        ego = next(e for e in first.entities if e.id.startswith("ego"))
        position = np.array([ego.cubes[0].pose.position.x, ego.cubes[0].pose.position.y])
        assert np.hypot(*position) < NEAR_M, (mode, position)
        # the frame tree: scene is the root, world hangs below it, the ego below world
        transforms = of_schema(messages, "foxglove.FrameTransform", FrameTransform)
        assert all(tf.child_frame_id != "scene" for _, _, tf in transforms), mode
        (link,) = [tf for _, _, tf in transforms if tf.child_frame_id == "world"]
        assert link.parent_frame_id == "scene"
        ego_tf = next(tf for t, ns, tf in transforms if t == "/tf")
        rear_axle = np.array([ego_tf.translation.x + link.translation.x, ego_tf.translation.y + link.translation.y])
        assert np.hypot(*(rear_axle - position)) <= EGO.length, mode  # the box centre is ahead of the rear axle


def test_recordings_still_rescore_exactly(recordings):
    for mode, path in recordings.items():
        found = rescore(read_recording(path))
        assert found.ok and found.checked > 50, (mode, found.differences[:3])


class Captured:
    """What a render put on its figure when each frame was written."""

    def __init__(self) -> None:
        self.frames: list[dict] = []

    def grab(self, fig) -> None:
        renderer = fig.canvas.get_renderer()
        (legend,) = fig.legends
        self.frames.append(
            {
                "legend": [t.get_text() for t in legend.get_texts()],
                "texts": [t.get_text() for ax in fig.axes for t in [*ax.texts, ax.title]]
                + [t.get_text() for t in legend.get_texts()],
                "figure": fig.bbox,
                "map": fig.axes[0].get_tightbbox(renderer),
                "legend_box": legend.get_window_extent(renderer),
            }
        )


@pytest.fixture
def captured(monkeypatch) -> Captured:
    """Capture every frame as it is saved: a PNG through ``savefig``, a GIF frame through ``GifFrames.grab``."""
    from matplotlib.figure import Figure

    capture = Captured()
    savefig, grab = Figure.savefig, render_module.GifFrames.grab

    def save(self, *args, **kwargs):
        capture.grab(self)
        return savefig(self, *args, **kwargs)

    def grab_frame(self):
        capture.grab(self.canvas.fig)
        return grab(self)

    monkeypatch.setattr(Figure, "savefig", save)
    monkeypatch.setattr(render_module.GifFrames, "grab", grab_frame)
    return capture


def numbers(texts: list[str]) -> list[float]:
    return [float(x) for text in texts for x in re.findall(r"(?<![\w.+-])\d+\.\d+", text)]


def test_the_gif_has_a_legend_scores_x100_and_one_shot_only_in_pseudo_mode(recordings, captured, tmp_path):
    pseudo = read_recording(recordings["pseudo"], images=True)
    render_module.render(pseudo, tmp_path / "pseudo.gif")
    assert len(captured.frames) == len(pseudo.frames) == 12
    closed = read_recording(recordings["closed-loop"], images=True)
    render_module.render(closed, tmp_path / "closed.png")
    frames = {"pseudo": captured.frames[:12], "closed-loop": captured.frames[12:]}
    for mode, shown in frames.items():
        for frame in shown:
            for label in ("ego", "plan as tracked", "route", "vehicle", "pedestrian", "stop line, red light"):
                assert label in frame["legend"], (mode, label)
            assert ("driven so far" in frame["legend"]) == (mode == "closed-loop")
            assert any("one-shot" in t for t in frame["texts"]) == (mode == "pseudo"), mode
            values = numbers(frame["texts"])
            assert values and max(values) > 1.0 and all(0.0 <= v <= 100.0 for v in values), (mode, values)
            # the top-down view and the legend fit the figure and do not overlap
            fig, view, legend = frame["figure"], frame["map"], frame["legend_box"]
            assert fig.x0 < view.x0 and view.x1 < fig.x1 and fig.y0 < view.y0 and view.y1 < fig.y1, (mode, view)
            assert fig.x0 <= legend.x0 and legend.x1 <= fig.x1 and fig.y0 <= legend.y0 and legend.y1 <= fig.y1
            assert legend.x0 >= view.x1, mode
    gif = Image.open(tmp_path / "pseudo.gif")
    for i in range(gif.n_frames):  # one palette for all frames: every legend colour survives in each
        gif.seek(i)
        colors = np.array([rgb for _, rgb in gif.convert("RGB").getcolors(maxcolors=1 << 16)])
        for color in ("#f08a1c", "#f2d41c", "#3b6fd8", "#e02020"):  # pedestrian, ego, vehicle, red light
            error = np.abs(colors - np.array(ImageColor.getrgb(color))).max(axis=1).min()
            assert error <= 8, (i, color, error)
    last = frames["pseudo"][-1]["texts"]
    assert any(f"EPDMS {100 * pseudo.result['epdms']:.1f}" in t for t in last)
    s2 = next(f for f in pseudo.frames if f.key == "s2/4")
    assert any(f"{100 * s2.subscores['nc']:5.1f}" in t and "s2/4" in t for t in last)
