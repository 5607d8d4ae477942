"""Scenario logs in MCAP: exact round trips, deterministic bytes, clear errors on bad files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from scenarios.mcap_io import SCHEMAS, read_scenario, write_scenario
from scenarios.mcap_util import McapFileError
from scenarios.testing import world_w_scenario


@pytest.fixture
def scene():
    return world_w_scenario(
        boxes=[{"x": 20.0, "y": 0.0, "vx": 5.0}, {"x": 40.0, "y": 3.5}], with_light=True, variants=3
    )


def _assert_same(a, b):
    assert a.content_hash == b.content_hash
    np.testing.assert_array_equal(a.ego.states, b.ego.states)
    np.testing.assert_array_equal(a.tracks.x, b.tracks.x)
    np.testing.assert_array_equal(a.tracks.valid, b.tracks.valid)
    assert [lane.id for lane in a.roadmap.lanes] == [lane.id for lane in b.roadmap.lanes]
    assert a.instruction == b.instruction and a.variants[0].id == b.variants[0].id


def test_round_trip_is_exact(tmp_path, scene):
    path = write_scenario(scene, tmp_path / "w.mcap")
    _assert_same(scene, read_scenario(path))


def test_round_trip_of_generated_scenes(tmp_path, generated_scenes):
    for scene_type, scene in generated_scenes.items():
        back = read_scenario(write_scenario(scene, tmp_path / f"{scene_type.value}.mcap"))
        _assert_same(scene, back)
        for name in ("heading", "vx", "vy"):
            np.testing.assert_array_equal(getattr(scene.tracks, name), getattr(back.tracks, name))
        np.testing.assert_array_equal(scene.lights.states, back.lights.states)


def test_same_scenario_same_bytes(tmp_path, scene):
    a = write_scenario(scene, tmp_path / "a.mcap").read_bytes()
    b = write_scenario(scene, tmp_path / "b.mcap").read_bytes()
    assert a == b


def test_foxglove_channels_decode(tmp_path, scene):
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    path = write_scenario(scene, tmp_path / "w.mcap")
    counts = {"/map": 0, "/scene": 0, "/tf": 0}
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=list(counts)):
            cls = FrameTransform if channel.topic == "/tf" else SceneUpdate
            decoded = cls.FromString(message.data)
            counts[channel.topic] += 1
            if channel.topic == "/scene":
                ids = {e.id for e in decoded.entities}
                assert {"ego", "agents", "lights"} <= ids
            assert schema.name == cls.DESCRIPTOR.full_name
    assert counts == {"/map": 1, "/scene": scene.num_steps, "/tf": scene.num_steps}


def test_empty_file(tmp_path):
    path = tmp_path / "empty.mcap"
    path.write_bytes(b"")
    with pytest.raises(McapFileError, match="empty file"):
        read_scenario(path)


def test_missing_file(tmp_path):
    with pytest.raises(McapFileError, match="no such file"):
        read_scenario(tmp_path / "nope.mcap")


def test_foreign_file(tmp_path):
    path = tmp_path / "notes.mcap"
    path.write_text("this is not an mcap file\n" * 10)
    with pytest.raises(McapFileError, match="not an MCAP file") as info:
        read_scenario(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("fraction", [0.02, 0.3, 0.5, 0.7, 0.95, 0.999])
def test_truncated_file(tmp_path, scene, fraction):
    data = write_scenario(scene, tmp_path / "full.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: max(9, int(len(data) * fraction))])
    with pytest.raises(McapFileError, match=r"truncated|corrupt") as info:
        read_scenario(cut)
    assert str(cut) in str(info.value)


def test_mcap_from_elsewhere(tmp_path):
    path = tmp_path / "other.mcap"
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library="someone else")
        sid = writer.register_schema("sensor_msgs/Imu", "jsonschema", b"{}")
        cid = writer.register_channel("/imu", "json", sid)
        writer.add_message(cid, log_time=0, data=b'{"ax": 1}', publish_time=0)
        writer.finish()
    with pytest.raises(McapFileError, match="not a metis-eval scenario log: missing channel"):
        read_scenario(path)


def _rewrite(src, dst, edit):
    """Copy an MCAP, passing every (topic, decoded json) through ``edit`` (None drops the message)."""
    with src.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        records = list(reader.iter_messages())
    with dst.open("wb") as out:
        writer = Writer(out)
        writer.start()
        schema_ids, channel_ids = {}, {}
        for sid, schema in summary.schemas.items():
            schema_ids[sid] = writer.register_schema(schema.name, schema.encoding, schema.data)
        for cid, ch in summary.channels.items():
            channel_ids[cid] = writer.register_channel(ch.topic, ch.message_encoding, schema_ids[ch.schema_id])
        for _, channel, message in records:
            data = message.data
            if channel.message_encoding == "json":
                data = edit(channel.topic, json.loads(data))
                if data is None:
                    continue
                data = json.dumps(data).encode() if not isinstance(data, bytes) else data
            writer.add_message(
                channel_ids[channel.id], log_time=message.log_time, data=data, publish_time=message.publish_time
            )
        writer.finish()


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (
            lambda t, d: {k: v for k, v in d.items() if k != "state"} if t == "/scenario/ego" and d["step"] == 5 else d,
            "ego[step 5].state",
        ),
        (
            lambda t, d: {**d, "state": d["state"][:7]} if t == "/scenario/ego" and d["step"] == 3 else d,
            "ego[step 3].state",
        ),
        (
            lambda t, d: (
                {**d, "x": ["a"] * len(d["x"])} if t == "/scenario/tracks" and d["step"] == 2 and d["x"] else d
            ),
            "tracks[step 2].x",
        ),
        (lambda t, d: None if t == "/scenario/ego" and d["step"] == 9 else d, "step 9 missing"),
        (lambda t, d: {**d, "scenario_type": "teleport"} if t == "/scenario/header" else d, "header.scenario_type"),
        (lambda t, d: b"{not json" if t == "/scenario/lights" and d["step"] == 1 else d, "is not JSON"),
        (
            lambda t, d: (
                {**d, "ids": [999] + d["ids"][1:]} if t == "/scenario/tracks" and d["step"] == 4 and d["ids"] else d
            ),
            "tracks[step 4].ids",
        ),
    ],
)
def test_schema_violations_name_the_field(tmp_path, scene, edit, needle):
    src = write_scenario(scene, tmp_path / "ok.mcap")
    bad = tmp_path / "bad.mcap"
    _rewrite(src, bad, edit)
    with pytest.raises(McapFileError) as info:
        read_scenario(bad)
    message = str(info.value)
    assert needle in message and str(bad) in message


def test_tampered_values_fail_the_content_hash(tmp_path, scene):
    src = write_scenario(scene, tmp_path / "ok.mcap")
    bad = tmp_path / "bad.mcap"
    _rewrite(
        src,
        bad,
        lambda t, d: (
            {**d, "state": [d["state"][0] + 1.0, *d["state"][1:]]} if t == "/scenario/ego" and d["step"] == 0 else d
        ),
    )
    with pytest.raises(McapFileError, match="content hash mismatch"):
        read_scenario(bad)


def test_wrong_schema_name(tmp_path, scene):
    src = write_scenario(scene, tmp_path / "ok.mcap")
    with src.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        records = list(reader.iter_messages())
    bad = tmp_path / "renamed.mcap"
    with bad.open("wb") as out:
        writer = Writer(out)
        writer.start()
        ids = {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas[ch.schema_id]
            name = "other.Thing" if ch.topic == "/scenario/ego" else schema.name
            ids[cid] = writer.register_channel(
                ch.topic, ch.message_encoding, writer.register_schema(name, schema.encoding, schema.data)
            )
        for _, channel, message in records:
            writer.add_message(
                ids[channel.id], log_time=message.log_time, data=message.data, publish_time=message.publish_time
            )
        writer.finish()
    with pytest.raises(McapFileError, match=r"/scenario/ego has schema 'other\.Thing'"):
        read_scenario(bad)


def test_schemas_are_json_schema_documents():
    for topic, (name, data) in SCHEMAS.items():
        doc = json.loads(data)
        assert doc["type"] == "object" and doc["properties"], topic
        assert name.startswith("metis_eval.")


def test_a_read_scenario_keeps_the_bytes_it_came_from(tmp_path, scene):
    import dataclasses

    from scenarios.mcap_io import read_scenario_bytes, scenario_bytes, source_bytes

    path = write_scenario(scene, tmp_path / "s.mcap")
    loaded = read_scenario(path)
    assert source_bytes(loaded) == path.read_bytes()
    assert source_bytes(scene) == scenario_bytes(scene)  # built in memory: encoded
    derived = dataclasses.replace(loaded, instruction="turn left")
    assert source_bytes(derived) == scenario_bytes(derived) != path.read_bytes()  # a new scenario: encoded afresh
    _assert_same(read_scenario_bytes(source_bytes(loaded), "attached"), scene)


def test_bytes_in_memory_are_checked_as_a_file_is(scene):
    from scenarios.mcap_io import read_scenario_bytes, scenario_bytes

    data = scenario_bytes(scene)
    with pytest.raises(McapFileError, match=r"recording\.mcap\[scenario\.mcap\].*truncated"):
        read_scenario_bytes(data[: len(data) // 2], "recording.mcap[scenario.mcap]")
    with pytest.raises(McapFileError, match=r"x\.mcap.*empty file"):
        read_scenario_bytes(b"", "x.mcap")
