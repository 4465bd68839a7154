"""ROS 2 in, ROS 2 out (`--output-encoding`): the annotated copy of a ROS 2 bag, and its
sidecar, are ROS 2 bags that rosbags (a ROS 2 reader with no ROS install) opens and
deserialises in full; the new messages re-serialise to the same bytes (their CDR layout is
the one their definitions say); the standard types' definitions are the ones ROS 2 ships; a
Foxglove input keeps protobuf; both encodings carry the same boxes."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from mcaptools.eval.truth import read_boxes
from mcaptools.io.ros2msg import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    DEFINITION_SEPARATOR,
    IMAGE,
    IMAGE_ANNOTATIONS,
    MARKER_ARRAY,
    POINT_CLOUD2,
    TF_MESSAGE,
    full_definition,
)
from mcaptools.names import DETECTIONS, TRACKS
from mcaptools.pipeline import PipelineConfig, annotate_log
from tests.conftest import SAMPLE_LOGS as SAMPLES
from tests.support.doubles import BlobDetector
from tests.support.logs import write_log

rosbags = pytest.importorskip("rosbags", reason="rosbags (the test extra) reads ROS 2 bags")
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

NIGHT = SAMPLES / "night_ros2.mcap"
DAY = SAMPLES / "day_foxglove.mcap"
NEW_TYPES = {
    "sensor_msgs/msg/Image",
    "foxglove_msgs/msg/ImageAnnotations",
    "mcaptools/msg/PedestrianBoxes",
    "visualization_msgs/msg/MarkerArray",
}


@pytest.fixture(scope="module")
def night(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The ROS 2 sample annotated (default, sidecar, protobuf forced), bundled detector."""
    work = tmp_path_factory.mktemp("ros2")
    outs = {
        "auto": PipelineConfig(),
        "sidecar": PipelineConfig(only_annotations=True),
        "protobuf": PipelineConfig(output_encoding="protobuf"),
    }
    paths = {}
    for name, config in outs.items():
        paths[name] = work / f"{name}.mcap"
        report = annotate_log(NIGHT, paths[name], config)
        assert report.mixed_encodings == (name == "protobuf")
    return paths


def header_and_channels(path: Path) -> tuple[str, set[tuple[str, str, str]], int]:
    """The profile, {(message encoding, schema encoding, schema name)} and message count."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        kinds = {
            (
                c.message_encoding,
                summary.schemas[c.schema_id].encoding,
                summary.schemas[c.schema_id].name,
            )
            for c in summary.channels.values()
        }
        return reader.get_header().profile, kinds, summary.statistics.message_count


def read_all(path: Path) -> tuple[Counter[str], int]:
    """Every message deserialised by rosbags (types from the file's own definitions); each
    new message re-serialised and compared byte for byte. Per type counts, and how many
    were compared."""
    counts: Counter[str] = Counter()
    compared = 0
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for connection, _, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            counts[connection.msgtype] += 1
            if connection.msgtype in NEW_TYPES:
                again = reader.typestore.serialize_cdr(msg, connection.msgtype)
                assert bytes(again) == bytes(raw), connection.topic
                compared += 1
    return counts, compared


def test_the_copy_of_a_ros2_bag_is_a_ros2_bag(night: dict[str, Path]) -> None:
    profile, kinds, messages = header_and_channels(night["auto"])
    assert profile == "ros2"
    assert {(m, e) for m, e, _ in kinds} == {("cdr", "ros2msg")}
    assert {name for _, _, name in kinds} >= NEW_TYPES
    counts, compared = read_all(night["auto"])
    assert sum(counts.values()) == messages  # every message, old and new
    assert compared == sum(counts[t] for t in NEW_TYPES) > 0
    assert counts["visualization_msgs/msg/MarkerArray"] == counts["sensor_msgs/msg/CameraInfo"]


def test_the_ros2_sidecar_is_a_ros2_bag(night: dict[str, Path]) -> None:
    profile, kinds, messages = header_and_channels(night["sidecar"])
    assert profile == "ros2"
    assert {name for _, _, name in kinds} == NEW_TYPES
    counts, compared = read_all(night["sidecar"])
    assert sum(counts.values()) == messages == compared


def test_both_encodings_carry_the_same_boxes(night: dict[str, Path]) -> None:
    ros2 = read_boxes(night["auto"], (DETECTIONS, TRACKS)).channels
    protobuf = read_boxes(night["protobuf"], (DETECTIONS, TRACKS)).channels
    assert ros2.keys() == protobuf.keys()
    total = 0
    for suffix, cameras in protobuf.items():
        assert ros2[suffix].keys() == cameras.keys()
        for camera, by_stamp in cameras.items():
            assert ros2[suffix][camera].keys() == by_stamp.keys()
            for stamp, boxes in by_stamp.items():
                other = ros2[suffix][camera][stamp]
                total += len(boxes)
                for column in ("xyxy", "score", "source", "track_id", "range_m"):
                    assert np.array_equal(getattr(other, column), getattr(boxes, column))
    assert total > 0


def test_a_forced_protobuf_copy_of_a_ros2_bag_mixes_encodings(night: dict[str, Path]) -> None:
    profile, kinds, _ = header_and_channels(night["protobuf"])
    assert profile == "ros2"
    assert {(m, e) for m, e, _ in kinds} == {("cdr", "ros2msg"), ("protobuf", "protobuf")}


def test_a_foxglove_log_keeps_protobuf_unless_asked(tmp_path: Path) -> None:
    src = write_log(tmp_path / "in.mcap", blob=(20, 10, 36, 40))
    for choice, new in (("auto", "protobuf"), ("ros2", "cdr")):
        out = tmp_path / f"{choice}.mcap"
        annotate_log(src, out, PipelineConfig(output_encoding=choice), detector=BlobDetector())
        _, kinds, _ = header_and_channels(out)
        encodings = {m for m, _, name in kinds if name in NEW_TYPES or "." in name}
        assert new in encodings
        assert ("cdr" in encodings) == (choice == "ros2")
    assert not annotate_log(
        src, tmp_path / "x.mcap", PipelineConfig(output_encoding="ros2"), detector=BlobDetector()
    ).mixed_encodings


def parsed(name: str) -> dict[str, object]:
    """rosbags' field definitions of every type in our definition text of `name`."""
    own, *deps = full_definition(name).split(DEFINITION_SEPARATOR + "\n")
    types = dict(get_types_from_msg(own, name))
    for section in deps:
        head, body = section.split("\n", 1)
        package, short = head.removeprefix("MSG: ").split("/")
        types.update(get_types_from_msg(body, f"{package}/msg/{short}"))
    return types


@pytest.mark.parametrize("store", [Stores.ROS2_HUMBLE, Stores.ROS2_JAZZY])
@pytest.mark.parametrize(
    "name", [IMAGE, COMPRESSED_IMAGE, POINT_CLOUD2, CAMERA_INFO, TF_MESSAGE, MARKER_ARRAY]
)
def test_standard_definitions_are_ros2s(store: Stores, name: str) -> None:
    """The standard types as Humble and Jazzy compile them, field for field (name, type,
    array kind): a subscriber (`ros2 bag play` to RViz) deserialises with its compiled type,
    not the bag's text. Constants are Jazzy's (Humble lacks Marker.ARROW_STRIP; constants are
    not on the wire). foxglove_msgs and mcaptools are not in rosbags' stores: their layout is
    held to their own text by the re-serialisation above."""
    shipped = get_typestore(store).fielddefs
    ours = parsed(name)
    assert name in ours
    for type_name, (constants, fields) in ours.items():  # type: ignore[misc]
        assert shipped[type_name][1] == fields, type_name
        if store == Stores.ROS2_JAZZY:
            assert shipped[type_name][0] == constants, type_name


def test_our_own_types_are_what_their_text_says() -> None:
    types = parsed(IMAGE_ANNOTATIONS)
    assert [f[0] for f in types[IMAGE_ANNOTATIONS][1]] == ["circles", "points", "texts"]
    points = types["foxglove_msgs/msg/PointsAnnotation"]
    assert [f[0] for f in points[1]] == [  # type: ignore[index]
        "timestamp",
        "type",
        "points",
        "outline_color",
        "outline_colors",
        "fill_color",
        "thickness",
    ]


def test_both_encodings_carry_the_same_cubes(night: dict[str, Path]) -> None:
    """The scene decoders (`mcaptools export --format rerun` reads them) give the same cubes
    from foxglove.SceneUpdate and from visualization_msgs/MarkerArray."""
    from mcaptools.io.read import decoded
    from mcaptools.types import SceneMessage

    def cubes(path: Path) -> list[tuple[int, str, list[float], str]]:
        out = []
        for message in decoded(path):
            if isinstance(message, SceneMessage):
                for c in message.cubes:
                    track = c.entity_id.rsplit("#", 1)[-1]
                    out.append((message.stamp_ns, track, [*c.centre, *c.size], c.label))
        return out

    ros2, protobuf = cubes(night["auto"]), cubes(night["protobuf"])
    assert len(ros2) == len(protobuf) > 0
    for a, b in zip(ros2, protobuf, strict=True):
        assert a[0] == b[0] and a[1] == b[1] and a[3] == b[3]
        np.testing.assert_allclose(a[2], b[2], rtol=0, atol=1e-6)  # MarkerArray: float64 too


def test_both_encodings_give_the_cubes_the_same_lifetime(night: dict[str, Path]) -> None:
    """A cube and its label vanish SCENE_LIFETIME_NS (0.3 s) after their frame unless
    renewed: in a MarkerArray builtin_interfaces/Duration (sec, nanosec), in a SceneUpdate
    google.protobuf.Duration (seconds, nanos)."""
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    from mcaptools.annotations import SCENE_LIFETIME_NS

    want = divmod(SCENE_LIFETIME_NS, 1_000_000_000)
    assert want == (0, 300_000_000)
    with AnyReader([night["auto"]], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        scene = [c for c in r.connections if c.msgtype == MARKER_ARRAY]
        markers = [
            m
            for connection, _, raw in r.messages(connections=scene)
            for m in r.deserialize(raw, connection.msgtype).markers
        ]
    assert markers and {(m.lifetime.sec, m.lifetime.nanosec) for m in markers} == {want}
    with night["protobuf"].open("rb") as f:
        entities = [
            e
            for _, _, message in make_reader(f).iter_messages(topics=["/pedestrians/scene"])
            for e in SceneUpdate.FromString(message.data).entities
        ]
    assert entities and {(e.lifetime.seconds, e.lifetime.nanos) for e in entities} == {want}


def test_pymcap_cli_doctor_finds_no_error(night: dict[str, Path]) -> None:
    """pymcap-cli's doctor (not a dependency: run where it is installed, on PATH or in
    MCAPTOOLS_PYMCAP_CLI) reports no error on outputs of both encodings, the ROS 2 sidecar
    and the ROS 2 sample input."""
    import json
    import os
    import shutil
    import subprocess

    doctor = os.environ.get("MCAPTOOLS_PYMCAP_CLI") or shutil.which("pymcap-cli")
    if doctor is None:
        pytest.skip("pymcap-cli is not installed (pip install pymcap-cli, in its own venv)")
    for path in (*night.values(), NIGHT):
        result = subprocess.run(
            [doctor, "doctor", str(path), "--format", "jsonl"],
            capture_output=True,
            text=True,
            check=False,
        )
        lines = [json.loads(line) for line in result.stdout.splitlines() if line.strip()]
        summary = [r for r in lines if r.get("type") == "summary"]
        errors = [r for r in lines if r.get("severity") == "error"]
        assert summary and summary[0]["errors"] == 0 and not errors, (path, errors)
