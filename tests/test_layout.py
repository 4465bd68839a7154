"""The layout `ped-annotate --layout` and `mcaptools layout` write, held to the format the
current Lichtblick source reads (github.com/lichtblick-suite/lichtblick, the files named at
each constant below) and to the log it is for: the day sample annotated (Foxglove protobuf)
and the night sample annotated (ROS 2), through the command line."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from mcaptools.cli import annotate_app, app
from mcaptools.io.read import LogReader
from mcaptools.io.sync import TransformTree
from tests.conftest import SAMPLE_LOGS
from tests.support.logs import write_log

runner = CliRunner()


# -- Lichtblick's format -------------------------------------------------------------------


def ros_datatype(name: str) -> set[str]:
    """A ROS datatype's spellings, as addRosDataType expands it
    (packages/suite-base/src/panels/ThreeDeeRender/ros.ts): ROS 1, ROS 2 and protobuf."""
    package, leaf = name.split("/", 1)
    return {name, f"{package}/msg/{leaf}", "ros." + name.replace("/", ".")}


def foxglove_schema(name: str) -> set[str]:
    """A Foxglove schema's spellings, as addFoxgloveSchema expands it
    (packages/suite-base/src/util/foxgloveSchemas.ts)."""
    leaf = name.split(".", 1)[1]
    return {name, f"foxglove_msgs/{leaf}", f"foxglove_msgs/msg/{leaf}", f"foxglove::{leaf}"}


PANEL_TYPES = {"Image", "3D"}
"""The `type` of the Image and 3D panels (packages/suite-base/src/panels/index.ts, getBuiltin);
a panel's id is its type, "!" and a name (packages/suite-base/src/util/layout.ts,
getPanelIdForType and getPanelTypeFromId)."""
LAYOUT_OBJECTS = ("configById", "globalVariables")
"""What validateLayoutData requires to be objects (packages/suite-base/src/util/layout.ts);
`playbackConfig` must be an object with a number `speed`, `userNodes` (optional) an object,
`layout` (optional) a string or an object, `version` (optional) a number."""
LAYOUT_KEYS = {"configById", "layout", "globalVariables", "playbackConfig", "userNodes", "version"}
"""LayoutData's fields (packages/suite-base/src/context/CurrentLayoutContext/actions.ts), but
the deprecated savedProps."""
MAX_SUPPORTED_LAYOUT_VERSION = 1
"""packages/suite-base/src/providers/CurrentLayoutProvider/constants.ts."""
SPLIT_KEYS = {"first", "second", "direction", "splitPercentage"}
SPLIT_DIRECTIONS = {"row", "column"}
"""A split of the layout tree (react-mosaic's MosaicParent as packages/suite-base/src/util/
layout.ts builds one in createAddUpdates, with the splitPercentage of
packages/suite-base/src/dataSources/SampleNuscenesLayout.json)."""
IMAGE_MODE_KEYS = {"imageTopic", "calibrationTopic", "annotations", "synchronize"}
"""ImageModeConfig's fields a layout sets (packages/suite-base/src/panels/ThreeDeeRender/
IRenderer.ts); each annotation's settings are ImageAnnotationSettings, {"visible": bool}."""
RENDERER_KEYS = {
    "cameraState",
    "followTf",
    "followMode",
    "scene",
    "publish",
    "transforms",
    "topics",
    "layers",
    "imageMode",
}
"""RendererConfig's fields, the config of both the Image and the 3D panel
(packages/suite-base/src/panels/ThreeDeeRender/IRenderer.ts)."""
FOLLOW_MODES = {"follow-pose", "follow-position", "follow-none"}
"""FollowMode (packages/suite-base/src/panels/ThreeDeeRender/IRenderer.ts)."""
SCENE_TRANSFORMS_KEYS = {
    "editable",
    "showLabel",
    "labelSize",
    "axisScale",
    "lineWidth",
    "lineColor",
    "enablePreloading",
    "maxPreloadMessages",
}
"""RendererConfig.scene.transforms (packages/suite-base/src/panels/ThreeDeeRender/IRenderer.ts)."""
FRAME_KEY_PREFIX = "frame:"
"""A transform frame's key in `transforms` (packages/suite-base/src/panels/ThreeDeeRender/
renderables/FrameAxes.ts)."""
TITLE_KEY = "lichtblickPanelTitle"
"""PANEL_TITLE_CONFIG_KEY (packages/suite-base/src/util/layout.ts)."""

IMAGE_SCHEMAS = (
    ros_datatype("sensor_msgs/Image")
    | ros_datatype("sensor_msgs/CompressedImage")
    | foxglove_schema("foxglove.RawImage")
    | foxglove_schema("foxglove.CompressedImage")
    | foxglove_schema("foxglove.CompressedVideo")
)
"""ALL_SUPPORTED_IMAGE_SCHEMAS (packages/suite-base/src/panels/ThreeDeeRender/renderables/
ImageMode/constants.ts)."""
CALIBRATION_SCHEMAS = ros_datatype("sensor_msgs/CameraInfo") | foxglove_schema(
    "foxglove.CameraCalibration"
)
"""ALL_SUPPORTED_CALIBRATION_SCHEMAS (the same file)."""
ANNOTATION_SCHEMAS = (
    foxglove_schema("foxglove.ImageAnnotations")
    | ros_datatype("visualization_msgs/ImageMarker")
    | ros_datatype("visualization_msgs/ImageMarkerArray")
    | {
        "foxglove_msgs/ImageMarkerArray",
        "foxglove_msgs/msg/ImageMarkerArray",
        "studio_msgs/ImageMarkerArray",
        "studio_msgs/msg/ImageMarkerArray",
        "webviz_msgs/ImageMarkerArray",
    }
)
"""ALL_SUPPORTED_ANNOTATION_SCHEMAS (packages/suite-base/src/panels/ThreeDeeRender/
renderables/ImageMode/annotations/ImageAnnotations.ts)."""
POINT_CLOUD_SCHEMAS = foxglove_schema("foxglove.PointCloud") | ros_datatype(
    "sensor_msgs/PointCloud2"
)
"""ALL_POINTCLOUD_DATATYPES (packages/suite-base/src/panels/ThreeDeeRender/renderables/
PointClouds.ts)."""
SCENE_SCHEMAS = (
    foxglove_schema("foxglove.SceneUpdate")
    | ros_datatype("visualization_msgs/MarkerArray")
    | ros_datatype("studio_msgs/MarkerArray")
)
"""SCENE_UPDATE_DATATYPES (renderables/SceneEntities.ts) and MARKER_ARRAY_DATATYPES
(renderables/Markers.ts, ros.ts)."""
THREE_D_SCHEMAS = POINT_CLOUD_SCHEMAS | SCENE_SCHEMAS


def validate_layout_data(data: Any) -> list[str]:
    """What Lichtblick's validateLayoutData (packages/suite-base/src/util/layout.ts) finds
    wrong with a parsed layout file, before it installs it: [] when nothing."""
    if not isinstance(data, dict):
        return ["expected an object"]
    errors = [
        f"missing or invalid {key!r}"
        for key in LAYOUT_OBJECTS
        if not isinstance(data.get(key), dict)
    ]
    playback = data.get("playbackConfig")
    if not isinstance(playback, dict) or not isinstance(playback.get("speed"), int | float):
        errors.append("missing or invalid 'playbackConfig'")
    if "userNodes" in data and not isinstance(data["userNodes"], dict):
        errors.append("invalid 'userNodes'")
    if data.get("layout") is not None and not isinstance(data["layout"], str | dict):
        errors.append("invalid 'layout'")
    version = data.get("version")
    if version is not None and not (
        isinstance(version, int) and version <= MAX_SUPPORTED_LAYOUT_VERSION
    ):
        errors.append("invalid 'version'")
    return errors


# -- the logs and their layouts ------------------------------------------------------------


SAMPLES = {"foxglove": "day_foxglove.mcap", "ros2": "night_ros2.mcap"}
CAMERA = "/camera/front/image"
LIDAR = "/lidar/top/points"


@pytest.fixture(scope="module")
def annotated(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, dict[str, Any]]]:
    """Each sample annotated by ped-annotate --layout: {encoding: (OUT, its layout)}."""
    work = tmp_path_factory.mktemp("layout")
    made = {}
    for encoding, name in SAMPLES.items():
        out, layout = work / f"{encoding}.mcap", work / f"{encoding}.json"
        result = runner.invoke(
            annotate_app, [str(SAMPLE_LOGS / name), str(out), "--quiet", "--layout", str(layout)]
        )
        assert result.exit_code == 0, result.output
        made[encoding] = (out, json.loads(layout.read_text()))
    return made


def schemas_of(*logs: Path) -> dict[str, str]:
    """{topic: schema name} of the logs, from their summaries (the mcap library's reader)."""
    topics = {}
    for log in logs:
        with log.open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None
        for channel in summary.channels.values():
            topics[channel.topic] = summary.schemas[channel.schema_id].name
    return topics


def transform_tree(log: Path) -> TransformTree:
    return TransformTree(LogReader(log).survey().transforms)


def panels(layout: dict[str, Any], kind: str) -> dict[str, dict[str, Any]]:
    return {k: v for k, v in layout["configById"].items() if k.split("!", 1)[0] == kind}


def leaves(node: Any) -> list[str]:
    """The panel ids of a layout tree, checking each split as react-mosaic reads it."""
    if isinstance(node, str):
        return [node]
    assert set(node) == SPLIT_KEYS, node
    assert node["direction"] in SPLIT_DIRECTIONS
    assert 0 < node["splitPercentage"] < 100
    return leaves(node["first"]) + leaves(node["second"])


ENCODINGS = list(SAMPLES)


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_the_layout_is_one_lichtblick_imports(
    encoding: str, annotated: dict[str, tuple[Path, dict[str, Any]]]
) -> None:
    _, layout = annotated[encoding]
    assert validate_layout_data(layout) == []
    assert set(layout) <= LAYOUT_KEYS
    placed = leaves(layout["layout"])
    assert sorted(placed) == sorted(layout["configById"]), "every panel placed, once"
    for panel_id, config in layout["configById"].items():
        kind, _, name = panel_id.partition("!")
        assert kind in PANEL_TYPES and name, panel_id
        assert set(config) - {TITLE_KEY, "foxglovePanelTitle"} <= RENDERER_KEYS, panel_id
        assert isinstance(config[TITLE_KEY], str)
        assert set(config["imageMode"]) <= IMAGE_MODE_KEYS
        for settings in config["imageMode"].get("annotations", {}).values():
            assert settings == {"visible": True}


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_every_topic_of_the_layout_is_in_the_log_with_a_schema_its_panel_shows(
    encoding: str, annotated: dict[str, tuple[Path, dict[str, Any]]]
) -> None:
    out, layout = annotated[encoding]
    schemas = schemas_of(out)
    for panel_id, config in panels(layout, "Image").items():
        mode = config["imageMode"]
        assert schemas[mode["imageTopic"]] in IMAGE_SCHEMAS, panel_id
        assert schemas[mode["calibrationTopic"]] in CALIBRATION_SCHEMAS, panel_id
        for topic in mode["annotations"]:
            assert schemas[topic] in ANNOTATION_SCHEMAS, (panel_id, topic)
    (three_d,) = panels(layout, "3D").values()
    for topic, settings in three_d["topics"].items():
        assert schemas[topic] in THREE_D_SCHEMAS and settings == {"visible": True}, topic


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_the_3d_panel_shows_the_cloud_the_transforms_and_the_cubes_from_the_vehicle(
    encoding: str, annotated: dict[str, tuple[Path, dict[str, Any]]]
) -> None:
    out, layout = annotated[encoding]
    (three_d,) = panels(layout, "3D").values()
    assert set(three_d["topics"]) == {LIDAR, "/pedestrians/scene"}
    tree = transform_tree(out)
    frames = tree.frames()
    assert frames == {"odom", "base_link", "lidar_top", "camera_front"}
    assert set(three_d["transforms"]) == {FRAME_KEY_PREFIX + f for f in frames}
    assert all(s == {"visible": True} for s in three_d["transforms"].values())
    assert set(three_d["scene"]["transforms"]) <= SCENE_TRANSFORMS_KEYS
    # the display frame is named: the vehicle's, whose root (odom, the log's fixed frame) is
    # the frame Lichtblick draws the scene in (Renderer.ts, #updateFixedFrameId)
    assert three_d["followTf"] == "base_link" and three_d["followMode"] in FOLLOW_MODES
    assert tree.root_of(three_d["followTf"]) == "odom"


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_every_camera_has_an_image_panel_with_its_pedestrians_and_one_on_its_depth(
    encoding: str, annotated: dict[str, tuple[Path, dict[str, Any]]]
) -> None:
    out, layout = annotated[encoding]
    schemas = schemas_of(out)
    cameras = [t for t, s in schemas.items() if s in IMAGE_SCHEMAS and t.startswith("/camera")]
    cameras = [t for t in cameras if not t.endswith(("/depth", "/depth_color"))]
    assert cameras == [CAMERA]
    shown = {c["imageMode"]["imageTopic"]: c["imageMode"] for c in panels(layout, "Image").values()}
    assert sorted(shown) == sorted([CAMERA, CAMERA + "/depth_color"])
    for topic in shown:
        assert shown[topic]["annotations"] == {CAMERA + "/pedestrians": {"visible": True}}
        assert shown[topic]["calibrationTopic"] == "/camera/front/camera_info"


def test_mcaptools_layout_writes_what_ped_annotate_wrote(
    annotated: dict[str, tuple[Path, dict[str, Any]]], tmp_path: Path
) -> None:
    out, layout = annotated["foxglove"]
    result = runner.invoke(app, ["layout", str(out), "--output", str(tmp_path / "day.json")])
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "day.json").read_text()) == layout
    assert "2 Image panels, 1 3D panel" in result.output


def test_a_sidecars_layout_shows_the_input_cameras_with_the_sidecars_annotations(
    tmp_path: Path,
) -> None:
    src, side, layout = SAMPLE_LOGS / SAMPLES["ros2"], tmp_path / "side.mcap", tmp_path / "l.json"
    args = [str(src), str(side), "-q", "--only-annotations", "--layout", str(layout)]
    assert runner.invoke(annotate_app, args).exit_code == 0
    written = json.loads(layout.read_text())
    assert CAMERA not in schemas_of(side)
    schemas = schemas_of(src, side)
    for config in panels(written, "Image").values():
        mode = config["imageMode"]
        assert schemas[mode["imageTopic"]] in IMAGE_SCHEMAS
        assert all(schemas[t] in ANNOTATION_SCHEMAS for t in mode["annotations"])
    assert {c["imageMode"]["imageTopic"] for c in panels(written, "Image").values()} == {
        CAMERA,
        CAMERA + "/depth_color",
    }


# -- bad input: one line naming the file, exit 2, no layout ---------------------------------


def not_mcap(tmp_path: Path) -> Path:
    path = tmp_path / "notes.mcap"
    path.write_text("camera front, lidar top\n")
    return path


def no_camera(tmp_path: Path) -> Path:
    return write_log(tmp_path / "lidar_only.mcap", frames=2, cameras=())


@pytest.mark.parametrize(
    ("make", "output", "says"),
    [
        (not_mcap, "layout.json", "not an MCAP file"),
        (no_camera, "layout.json", "no camera image topic"),
        (no_camera, "missing/layout.json", "does not exist"),
        (no_camera, "layout.mcap", "a layout is JSON"),
    ],
)
def test_bad_input_gives_one_line_naming_the_file_exit_2_and_no_layout(
    make: Any, output: str, says: str, tmp_path: Path
) -> None:
    log = make(tmp_path)
    layout = tmp_path / output
    result = runner.invoke(app, ["layout", str(log), "--output", str(layout)])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and says in lines[0], lines
    named = str(log) if output == "layout.json" else output
    assert named in lines[0]
    assert "Traceback" not in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == [log.name], "no layout, no partial"


def test_ped_annotate_refuses_a_layout_it_could_not_write_before_it_runs(
    tmp_path: Path,
) -> None:
    src, out = SAMPLE_LOGS / SAMPLES["foxglove"], tmp_path / "out.mcap"
    result = runner.invoke(
        annotate_app, [str(src), str(out), "--layout", str(tmp_path / "no" / "l.json")]
    )
    assert result.exit_code == 2 and "does not exist" in result.output
    assert not out.exists(), "refused before the run, not after it"
