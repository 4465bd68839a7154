"""A Foxglove / Lichtblick layout for an annotated log (`mcaptools layout`, `ped-annotate
--layout`): the JSON both viewers import (Lichtblick: View > Import layout from file…;
Foxglove: Layouts > Import from file).

For each camera C of the log: an Image panel on C with its image annotations turned on
(C/pedestrians: detections and tracks), and one on C/depth_color with the same annotations
(the depth image is the camera's pixel grid); below them a 3D panel with the point clouds, every
transform frame and the cubes of /pedestrians/scene, its display frame the vehicle's
(base_link; the viewer draws the scene in the root of that frame's tree, the log's fixed frame:
odom on a log with odometry, so the world stands still and the view rides with the vehicle).

The format, as Lichtblick reads it (`validateLayoutData`): `configById` maps panel ids
("TYPE!NAME") to their configs, `layout` arranges them in a tree of splits
({"first", "second", "direction": "row" | "column", "splitPercentage"}), and
`globalVariables`, `userNodes` and `playbackConfig` ({"speed"}) come with it. The Image and
3D panels share one config: `imageMode` ({"imageTopic", "calibrationTopic", "annotations":
{topic: {"visible"}}}), `topics` ({topic: {"visible"}}), `transforms` ({"frame:ID":
{"visible"}}), `followTf` (the display frame) and `followMode`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcaptools.errors import InputError, UsageError
from mcaptools.io.atomic import atomic_path, check_output
from mcaptools.io.read import LogReader
from mcaptools.io.sync import TransformTree
from mcaptools.names import BASE_FRAME, DEPTH_COLOR, SCENE_TOPIC
from mcaptools.sensors import annotated_topics, calibration_topic, derived_image

ANNOTATION_SCHEMAS = frozenset(
    {
        "foxglove.ImageAnnotations",
        "foxglove_msgs/msg/ImageAnnotations",
        "foxglove_msgs/ImageAnnotations",
    }
)
"""The image annotations an Image panel draws, as ped-annotate writes them (protobuf, ROS 2)
and as ROS 1 names them."""
IMAGE_PANEL, THREE_D_PANEL = "Image", "3D"
PANEL_TYPES = (IMAGE_PANEL, THREE_D_PANEL)
"""The viewers' panel types: the part of a panel id before the "!"."""
FOLLOW_MODE = "follow-pose"
"""The 3D view follows the display frame's position and heading."""
TITLE_KEYS = ("lichtblickPanelTitle", "foxglovePanelTitle")
"""Where Lichtblick and Foxglove keep a panel's own title."""
CAMERAS_SHARE = 45.0
"""Per cent of the height the camera panels take above the 3D panel."""
LAYOUT_SUFFIX = "_layout.json"
"""`mcaptools layout OUT.mcap` writes OUT_layout.json unless told where."""


@dataclass
class LogTopics:
    """What a layout needs of one or more logs opened together (an annotated log, or a log and
    its --only-annotations sidecar): each topic's schema, the cameras with their calibration
    topics, the point clouds and the transform frames."""

    paths: list[Path]
    schemas: dict[str, str] = field(default_factory=dict)
    """Topic -> schema name."""
    cameras: dict[str, str | None] = field(default_factory=dict)
    """Camera image topic -> its calibration topic (None: none)."""
    clouds: list[str] = field(default_factory=list)
    tree: TransformTree = field(default_factory=TransformTree)
    calibration_frames: list[str] = field(default_factory=list)


def read_topics(paths: Sequence[Path]) -> LogTopics:
    """The topics of the logs at `paths` (their summaries, or one pass where they have none);
    InputError naming the file when one is not an MCAP, or when none has a camera."""
    topics = LogTopics(list(paths))
    surveys = [LogReader(path).survey() for path in paths]
    for survey in surveys:
        names = {s.id: s.name for s in survey.schemas}
        for channel in survey.channels:
            topics.schemas.setdefault(channel.topic, names.get(channel.schema_id, ""))
        for t in survey.transforms:
            topics.tree.add(t)
        topics.calibration_frames += [c.frame_id for c in survey.calibrations.values()]
    images = sorted({t for s in surveys for t in s.topics_of_kind("image")})
    boxes = [t for s in surveys for t in s.topics_of_kind("boxes")]
    made_for = set(images) | annotated_topics(boxes)
    cameras = [t for t in images if not derived_image(t, made_for)]
    if not cameras:
        found = ", ".join(images) or "none"
        raise InputError(
            f"{_names(paths)}: no camera image topic (image topics: {found}); give the "
            "annotated log, or the input log beside its --only-annotations sidecar"
        )
    calibrations = sorted({t for s in surveys for t in s.topics_of_kind("calibration")})
    topics.cameras = {c: calibration_topic(c, cameras, calibrations) for c in cameras}
    topics.clouds = sorted({t for s in surveys for t in s.topics_of_kind("scan")})
    return topics


def layout_for(topics: LogTopics) -> dict[str, Any]:
    """The layout of the logs whose topics these are (see the module docstring)."""
    configs: dict[str, dict[str, Any]] = {}
    columns: list[Any] = []
    for i, camera in enumerate(topics.cameras, start=1):
        annotations = _annotations_of(camera, topics.schemas)
        image_id = f"{IMAGE_PANEL}!camera-{i}"
        configs[image_id] = _image_panel(camera, topics.cameras[camera], annotations, camera)
        depth = camera + DEPTH_COLOR
        if depth in topics.schemas:
            depth_id = f"{IMAGE_PANEL}!depth-{i}"
            configs[depth_id] = _image_panel(depth, topics.cameras[camera], annotations, depth)
            columns.append(_split([image_id, depth_id], "column"))
        else:
            columns.append(image_id)
    tree = _split(columns, "row")
    scene = [SCENE_TOPIC] if SCENE_TOPIC in topics.schemas else []
    if topics.clouds or scene:
        panel_id = f"{THREE_D_PANEL}!scene"
        configs[panel_id] = _three_d_panel(topics, [*topics.clouds, *scene])
        tree = {
            "first": tree,
            "second": panel_id,
            "direction": "column",
            "splitPercentage": CAMERAS_SHARE,
        }
    return {
        "configById": configs,
        "layout": tree,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
    }


def display_frame(topics: LogTopics) -> tuple[str, str]:
    """(the frame the 3D view follows, the root of its tree: the fixed frame the viewer draws
    in): the vehicle's base_link where the transforms name it, else the root with the most
    frames under it, else (a log without transforms) the cameras' frame."""
    tree = topics.tree
    frames = tree.frames()
    if BASE_FRAME in frames:
        follow = BASE_FRAME
    elif frames:
        roots = sorted(tree.root_of(f) for f in frames)
        follow = max(sorted(set(roots)), key=roots.count)
    elif topics.calibration_frames:
        follow = topics.calibration_frames[0]
    else:
        raise InputError(
            f"{_names(topics.paths)}: no transform (/tf_static, /tf) nor calibration names a "
            "frame for the 3D panel to display; record the sensors' transforms"
        )
    return follow, tree.root_of(follow) if follow in frames else follow


def write_layout(paths: Sequence[Path], out: Path, inputs: Sequence[Path] = ()) -> str:
    """Writes the layout of the logs at `paths` onto `out` atomically (never onto one of them
    or `inputs`); says what it holds."""
    check_layout_output(out, (*paths, *inputs))
    layout = layout_for(read_topics(paths))
    with atomic_path(out, (*paths, *inputs)) as tmp:
        tmp.write_text(json.dumps(layout, indent=2) + "\n")
    kinds = [panel_id.split("!", 1)[0] for panel_id in layout["configById"]]
    return ", ".join(_count(kinds.count(kind), f"{kind} panel") for kind in PANEL_TYPES)


def check_layout_output(out: Path, logs: Sequence[Path]) -> None:
    """UsageError or OutputError now for a layout file that could not be written: an MCAP
    name (a log's, or a typo for one), one of `logs`, or in a folder that does not exist."""
    if out.suffix.lower() == ".mcap":
        raise UsageError(f"{out}: a layout is JSON, not MCAP; give a .json file name")
    check_output(out, tuple(logs))


def default_output(log: Path) -> Path:
    """OUT_layout.json beside OUT."""
    return log.with_name(log.stem + LAYOUT_SUFFIX)


def _image_panel(
    topic: str, calibration: str | None, annotations: list[str], title: str
) -> dict[str, Any]:
    image_mode: dict[str, Any] = {"imageTopic": topic}
    if calibration is not None:
        image_mode["calibrationTopic"] = calibration
    image_mode["annotations"] = {a: {"visible": True} for a in annotations}
    image_mode["synchronize"] = False
    return {"imageMode": image_mode, **dict.fromkeys(TITLE_KEYS, title)}


def _three_d_panel(topics: LogTopics, shown: list[str]) -> dict[str, Any]:
    follow, fixed = display_frame(topics)
    frames = sorted(topics.tree.frames() or {follow})
    return {
        "followTf": follow,
        "followMode": FOLLOW_MODE,
        "topics": {topic: {"visible": True} for topic in shown},
        "transforms": {f"frame:{frame}": {"visible": True} for frame in frames},
        "scene": {"transforms": {"showLabel": True, "enablePreloading": True}},
        "imageMode": {},
        **dict.fromkeys(TITLE_KEYS, f"3D: {follow} in {fixed}"),
    }


def _annotations_of(camera: str, schemas: dict[str, str]) -> list[str]:
    """The image-annotation topics in camera C's namespace (C/pedestrians)."""
    return sorted(
        t
        for t, schema in schemas.items()
        if t.startswith(camera + "/") and schema in ANNOTATION_SCHEMAS
    )


def _split(nodes: list[Any], direction: str) -> Any:
    """`nodes` side by side (row) or one above the other (column), each an equal share."""
    if len(nodes) == 1:
        return nodes[0]
    return {
        "first": nodes[0],
        "second": _split(nodes[1:], direction),
        "direction": direction,
        "splitPercentage": round(100 / len(nodes), 3),
    }


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def _names(paths: Sequence[Path]) -> str:
    return " + ".join(str(p) for p in paths)
