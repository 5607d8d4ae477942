"""Rollout recordings: round trip, exact re-scoring, truncation, foreign files, Foxglove channels, CLI."""

from __future__ import annotations

import dataclasses
import io
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader
from mcap.writer import Writer
from PIL import Image
from typer.testing import CliRunner

from agents import make_agent
from metis_eval.cli.main import app
from metis_eval.recording import McapRecorder, read_recording, rescore, step_scores
from metis_eval.rollout import RolloutOptions, run_scenes
from scenarios.mcap_util import McapFileError, read_all_strict
from scenarios.suites import load_suite
from tests.fixtures.recordings import payloads

SCENES = ("mini-00003-cut_in", "mini-00006-unprotected_left_turn")


@pytest.fixture(scope="module")
def mini():
    suite = load_suite("mini")
    return {sid: suite.load(sid) for sid in SCENES}


class Collect:
    """A subscriber that keeps the events the recorder saw."""

    def __init__(self) -> None:
        self.steps, self.results = [], []

    def on_scene_start(self, scenario, options, agent) -> None:
        pass

    def on_step(self, event) -> None:
        self.steps.append(event)

    def on_scene_end(self, result) -> None:
        self.results.append(result)


def record(tmp_path, agent, scenes, mode, traffic="log", **options):
    recorder, collect = McapRecorder(tmp_path, suite="mini"), Collect()
    results = run_scenes(agent, scenes, RolloutOptions(mode=mode, traffic=traffic, **options), [recorder, collect])
    return recorder.paths, results, collect


@pytest.fixture(scope="module")
def closed_loop(tmp_path_factory, mini):
    out = tmp_path_factory.mktemp("closed")
    paths, results, collect = record(out, make_agent("constant_velocity"), [mini[SCENES[0]]], "closed-loop")
    return paths[0], results[0], collect


def test_round_trip_of_a_closed_loop_recording(closed_loop, mini):
    path, result, collect = closed_loop
    rec = read_recording(path)
    assert rec.complete and rec.lost_bytes == 0
    assert rec.scenario.content_hash == mini[SCENES[0]].content_hash
    assert rec.header["agent"] == "constant_velocity" and rec.header["mode"] == "closed-loop"
    assert [s.stage for s in rec.stages] == [1, 2]
    assert len(rec.steps) == len(collect.steps) == 16
    for recorded, event in zip(rec.steps, collect.steps, strict=True):
        np.testing.assert_array_equal(recorded.plan, event.plan.poses)
        plan = event.state.plans[-1]
        np.testing.assert_array_equal(recorded.issued_from, plan.issued_from)
        rows = event.state.executed[-len(recorded.ego) :]
        np.testing.assert_array_equal(recorded.ego, rows)
        assert recorded.subscores == {k: float(v) for k, v in event.info.subscores.items()}
    assert rec.result["epdms"] == result.epdms and rec.result["outcome"] == "scored"
    assert [s["epdms"] for s in rec.result["stages"]] == [s.epdms for s in result.stages]


def test_recording_is_deterministic_apart_from_wall_clock_fields(tmp_path, closed_loop, mini):
    again, _, _ = record(tmp_path, make_agent("constant_velocity"), [mini[SCENES[0]]], "closed-loop")
    assert payloads(closed_loop[0]) == payloads(again[0])


@pytest.mark.parametrize("mode", ["pseudo", "closed-loop"])
@pytest.mark.parametrize("name", ["constant_velocity", "human", "pdm_closed", "metis"])
def test_rescore_reproduces_every_recorded_score(tmp_path, mini, name, mode):
    traffic = "reactive" if name == "pdm_closed" else "log"  # one agent covers reactive traffic
    options = {"steps": 2, "num_samples": 3} if name == "metis" else {}  # best-of-3: still a selection
    paths, results, _ = record(tmp_path, make_agent(name, **options), list(mini.values()), mode, traffic, batch_size=2)
    assert len(paths) == 2 and all(r.scored for r in results), [r.error for r in results]
    for path in paths:
        found = rescore(read_recording(path))
        assert found.ok, found.differences[:5]
        assert found.checked > 100


def test_rescore_names_a_tampered_value(closed_loop):
    rec = read_recording(closed_loop[0])
    step = rec.steps[3]
    tampered_ego = step.ego.copy()
    tampered_ego[-1, 0] += 0.01
    steps = list(rec.steps)
    steps[3] = dataclasses.replace(step, ego=tampered_ego)
    found = rescore(dataclasses.replace(rec, steps=tuple(steps)))
    assert not found.ok
    assert "re-tracked plan" in found.differences[0] and f"step {step.step}" in found.differences[0]
    result = {**rec.result, "epdms": rec.result["epdms"] + 0.01}
    found = rescore(dataclasses.replace(rec, result=result))
    assert found.differences == (f"scene epdms: recorded {result['epdms']!r}, recomputed {rec.result['epdms']!r}",)


def rewrite(source: Path, target: Path, edit) -> None:
    """Copy an MCAP file message by message, passing each (topic, data) through ``edit``."""
    with source.open("rb") as f, target.open("wb") as out:
        reader = make_reader(f)
        writer = Writer(out)
        writer.start(profile="metis-eval-rollout", library="test")
        schemas, channels = {}, {}
        summary = reader.get_summary()
        for schema in summary.schemas.values():
            schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
        for channel in summary.channels.values():
            channels[channel.id] = writer.register_channel(
                channel.topic, channel.message_encoding, schemas[channel.schema_id]
            )
        for attachment in reader.iter_attachments():
            writer.add_attachment(0, 0, attachment.name, attachment.media_type, attachment.data)
        for _, channel, message in reader.iter_messages(log_time_order=False):
            data = edit(channel.topic, message.data)
            writer.add_message(channels[channel.id], message.log_time, data, message.publish_time)
        writer.finish()


def test_replay_rescore_exits_non_zero_naming_the_first_difference(tmp_path, closed_loop):
    def edit(topic, data):
        if topic == "/rollout/result":
            obj = json.loads(data)
            obj["stages"][1]["subscores"]["ep"] = 0.123
            return json.dumps(obj).encode()
        return data

    tampered = tmp_path / "tampered.mcap"
    rewrite(closed_loop[0], tampered, edit)
    ok = CliRunner().invoke(app, ["replay", str(closed_loop[0]), "--rescore", "--format", "json"])
    assert ok.exit_code == 0, ok.output
    assert json.loads(ok.stdout)["rescore"]["ok"] is True
    bad = CliRunner().invoke(app, ["replay", str(tampered), "--rescore", "--format", "json"])
    assert bad.exit_code == 1
    differences = json.loads(bad.stdout)["rescore"]["differences"]
    assert differences[0].startswith("stage 2 subscores.ep: recorded 0.123")


def test_replay_summary_and_render(tmp_path, closed_loop):
    out = CliRunner().invoke(
        app, ["replay", str(closed_loop[0]), "--format", "json", "--render", str(tmp_path / "a.gif")]
    )
    assert out.exit_code == 0, out.output
    summary = json.loads(out.stdout)
    for key in ("scene_id", "agent", "mode", "outcome", "epdms", "pdms", "stages", "complete", "checkpoint_sha256"):
        assert key in summary
    assert summary["outcome"] == "scored" and len(summary["stages"]) == 2
    gif = Image.open(tmp_path / "a.gif")
    assert gif.n_frames == 80  # one frame per driven tick
    png = CliRunner().invoke(app, ["replay", str(closed_loop[0]), "--render", str(tmp_path / "a.png")])
    assert png.exit_code == 0 and (tmp_path / "a.png").stat().st_size > 10_000
    table = CliRunner().invoke(app, ["replay", str(closed_loop[0])])
    assert table.exit_code == 0 and "constant_velocity" in table.stdout and "EPDMS" in table.stdout
    wrong = CliRunner().invoke(app, ["replay", str(closed_loop[0]), "--render", str(tmp_path / "a.avi")])
    assert wrong.exit_code == 2 and "expected a file ending in one of" in wrong.output


def test_foxglove_channels_decode(closed_loop):
    topics, messages = read_all_strict(closed_loop[0])
    assert topics["/scene"] == "foxglove.SceneUpdate" and topics["/camera"] == "foxglove.CompressedImage"
    by_topic = {}
    for m in messages:
        by_topic.setdefault(m.topic, []).append(m.data)
    history = SceneUpdate.FromString(by_topic["/scene"][10])  # the log's steps 0..t0 come first
    assert {e.id for e in history.entities} == {"ego", "agents", "lights"}
    scene = SceneUpdate.FromString(by_topic["/scene"][21 + 10])
    assert {"ego", "agents", "lights", "plan", "tracked"} <= {e.id for e in scene.entities}
    assert len(by_topic["/scene"]) == len(by_topic["/tf"]) == 21 + 80
    tf = FrameTransform.FromString(by_topic["/tf"][0])
    assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "ego")
    world = SceneUpdate.FromString(by_topic["/map"][0])
    assert any(e.id.startswith("lane/") for e in world.entities) and any(e.id == "route" for e in world.entities)
    image = CompressedImage.FromString(by_topic["/camera"][0])
    assert image.format == "jpeg"
    assert np.asarray(Image.open(io.BytesIO(image.data))).shape == (128, 128, 3)


def test_a_file_cut_before_its_scenario_ended_says_so(tmp_path, closed_loop):
    data = closed_loop[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:20_000])  # inside the embedded scenario log
    with pytest.raises(McapFileError, match=r"cut .* before the attachment ended"):
        read_recording(cut, strict=False)


@pytest.mark.parametrize("fraction", [0.6, 0.75, 0.9, 0.97])
def test_a_cut_file_is_rejected_strictly_and_recovered_tolerantly(tmp_path, closed_loop, fraction):
    data = closed_loop[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(McapFileError, match="truncated"):
        read_recording(cut)
    rec = read_recording(cut, strict=False)
    assert not rec.complete and rec.lost_bytes > 0
    assert rec.scenario.id == SCENES[0]
    assert 0 < len(rec.steps) < 16 or (len(rec.steps) == 16 and rec.result is None) or fraction > 0.9
    full = read_recording(closed_loop[0])
    for got, want in zip(rec.steps, full.steps, strict=False):
        np.testing.assert_array_equal(got.ego, want.ego)
    out = CliRunner().invoke(app, ["replay", str(cut)])
    assert out.exit_code == 2 and "truncated" in out.output
    out = CliRunner().invoke(app, ["replay", str(cut), "--tolerant", "--format", "json"])
    assert out.exit_code == 0 and json.loads(out.stdout)["lost_bytes"] > 0


def test_a_killed_run_loses_at_most_the_plan_in_progress(tmp_path):
    script = textwrap.dedent(
        f"""
        import os
        os.environ["SDL_VIDEODRIVER"] = "offscreen"
        from agents import make_agent
        from metis_eval.recording import McapRecorder
        from metis_eval.rollout import RolloutOptions, run_scenes
        from scenarios.suites import load_suite

        class Kill:
            n = 0
            def on_scene_start(self, *a): pass
            def on_scene_end(self, r): pass
            def on_step(self, event):
                self.n += 1
                if self.n == 11:
                    os._exit(9)

        scene = load_suite("mini").load("{SCENES[0]}")
        recorder = McapRecorder({str(tmp_path)!r})
        run_scenes(make_agent("constant_velocity"), [scene], RolloutOptions(), [recorder, Kill()])
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 9, proc.stderr
    part = tmp_path / f"{SCENES[0]}.closed-loop.mcap.part"
    assert part.exists() and not part.with_suffix("").exists()
    rec = read_recording(part, strict=False)
    # The recorder runs before the killer on step 11, so all 11 plans were flushed.
    assert len(rec.steps) == 11 and rec.result is None and not rec.complete


def test_foreign_and_broken_files_give_clear_errors(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("hello")
    with pytest.raises(McapFileError, match="not an MCAP file"):
        read_recording(text)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(McapFileError, match="empty file"):
        read_recording(empty)
    scenario_log = Path(load_suite("mini").root) / "scenes" / f"{SCENES[0]}.mcap"
    with pytest.raises(McapFileError, match="not a metis-eval rollout recording"):
        read_recording(scenario_log)
    missing = CliRunner().invoke(app, ["replay", str(tmp_path / "nope.mcap")])
    assert missing.exit_code == 2 and "no such file" in missing.output


def test_metis_with_video_records_predicted_frames(tmp_path, mini):
    # One sample: a predicted video per plan, not twelve.
    agent = make_agent("metis", steps=1, num_samples=1, with_video=True, show_future=True)
    paths, _results, _ = record(tmp_path, agent, [mini[SCENES[0]]], "closed-loop")
    _topics, messages = read_all_strict(paths[0])
    predicted = [m for m in messages if m.topic == "/camera/predicted"]
    assert len(predicted) == 16
    image = Image.open(io.BytesIO(CompressedImage.FromString(predicted[0].data).data))
    height, width = agent.policy.config.image_height, agent.policy.config.image_width
    assert image.size == (8 * width, height)  # the 8 future frames side by side
    assert read_recording(paths[0]).header["checkpoint_sha256"] == agent.checkpoint_sha256


def test_step_scores_are_opt_in_and_computable_from_a_recording(tmp_path, mini):
    scene = [mini[SCENES[0]]]
    plain, results, _ = record(tmp_path / "plain", make_agent("constant_velocity"), scene, "closed-loop")
    scored, with_steps, _ = record(
        tmp_path / "steps", make_agent("constant_velocity"), scene, "closed-loop", step_scores=True
    )
    assert results[0].epdms == with_steps[0].epdms  # no scored number reads them
    bare, full = read_recording(plain[0]), read_recording(scored[0])
    assert all(s.subscores == {} and s.reward == 0.0 for s in bare.steps)
    assert all(s.subscores for s in full.steps) and rescore(bare).ok and rescore(full).ok
    computed = step_scores(bare)
    assert [(c["step"], c["epdms"], c["subscores"]) for c in computed] == [
        (s.step, s.reward, s.subscores) for s in full.steps
    ]
    cli = CliRunner().invoke(app, ["replay", str(plain[0]), "--step-scores", "--format", "json"])
    assert cli.exit_code == 0 and len(json.loads(cli.stdout)["step_scores"]) == len(full.steps)
