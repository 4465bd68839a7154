"""Which topics a run processes (mcaptools/sensors.py), as a table of logs and requests."""

from __future__ import annotations

from pathlib import Path

import pytest

from mcaptools.errors import InputError, UsageError
from mcaptools.io.read import ChannelInfo, LogSurvey
from mcaptools.sensors import Sensors, select_sensors

FRONT, FRONT_INFO = "/camera/front/image", "/camera/front/camera_info"
LEFT, LEFT_INFO = "/camera/left/image", "/camera/left/camera_info"
BARE = "/bare/image"
"""A camera with no calibration in its namespace."""
TOP, REAR = "/lidar/top/points", "/lidar/rear/points"
KINDS = {
    FRONT: "image",
    LEFT: "image",
    BARE: "image",
    FRONT_INFO: "calibration",
    LEFT_INFO: "calibration",
    TOP: "scan",
    REAR: "scan",
}


def survey(*topics: str) -> LogSurvey:
    channels = [ChannelInfo(i, t, "cdr", 1, {}, KINDS[t]) for i, t in enumerate(topics)]
    return LogSurvey(Path("log.mcap"), 0, "", True, channels=channels)


Request = tuple[tuple[str, ...], str | None, bool]
"""(--camera topics, --lidar topic, whether a LiDAR is required: a run without a detector)."""
ANY: Request = ((), None, True)
DETECTS: Request = ((), None, False)

CASES: list[tuple[str, tuple[str, ...], Request, Sensors | str]] = [
    ("one camera, one lidar", (FRONT, FRONT_INFO, TOP), ANY, Sensors({FRONT: FRONT_INFO}, TOP)),
    (
        "two cameras, each its calibration by namespace",
        (FRONT, LEFT, LEFT_INFO, FRONT_INFO, TOP),
        ANY,
        Sensors({FRONT: FRONT_INFO, LEFT: LEFT_INFO}, TOP),
    ),
    (
        "one camera and one calibration pair up whatever their names",
        (BARE, FRONT_INFO, TOP),
        ANY,
        Sensors({BARE: FRONT_INFO}, TOP),
    ),
    (
        "a camera without calibration is left out",
        (FRONT, FRONT_INFO, LEFT, TOP),
        ANY,
        Sensors({FRONT: FRONT_INFO}, TOP),
    ),
    (
        "--camera picks one",
        (FRONT, FRONT_INFO, LEFT, LEFT_INFO, TOP),
        ((LEFT,), None, True),
        Sensors({LEFT: LEFT_INFO}, TOP),
    ),
    (
        "--camera of a topic that is no image",
        (FRONT, FRONT_INFO, TOP),
        ((TOP,), None, True),
        "usage: --camera /lidar/top/points is not an image topic",
    ),
    (
        "--camera without calibration, depth only",
        (FRONT, FRONT_INFO, LEFT, LEFT_INFO, BARE, TOP),
        ((BARE,), None, True),
        "input: camera /bare/image has no calibration topic",
    ),
    (
        "--camera without calibration, with a detector: on the camera alone",
        (FRONT, FRONT_INFO, LEFT, LEFT_INFO, BARE, TOP),
        ((BARE,), None, False),
        Sensors({BARE: None}, TOP),
    ),
    ("no calibration at all, depth only", (FRONT, TOP), ANY, "input: no camera with a calibration"),
    (
        "camera-only log with a detector",
        (FRONT, LEFT),
        DETECTS,
        Sensors({FRONT: None, LEFT: None}, None),
    ),
    ("camera-only log, depth only", (FRONT, FRONT_INFO), ANY, "input: no LiDAR"),
    (
        "two lidars",
        (FRONT, FRONT_INFO, TOP, REAR),
        ANY,
        "input: several LiDARs; choose one with --lidar",
    ),
    (
        "--lidar picks one",
        (FRONT, FRONT_INFO, TOP, REAR),
        ((), REAR, True),
        Sensors({FRONT: FRONT_INFO}, REAR),
    ),
    (
        "--lidar of a topic that is no scan",
        (FRONT, FRONT_INFO, TOP),
        ((), FRONT, True),
        "usage: --lidar /camera/front/image is not a point-cloud topic",
    ),
    ("nothing at all, with a detector", (), DETECTS, "input: no camera with a calibration"),
]


@pytest.mark.parametrize(
    ("topics", "request_", "expected"), [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_sensors_of_a_log(
    topics: tuple[str, ...], request_: Request, expected: Sensors | str
) -> None:
    cameras, lidar, lidar_required = request_
    if isinstance(expected, Sensors):
        assert select_sensors(survey(*topics), cameras, lidar, lidar_required) == expected
        return
    kind, message = expected.split(": ", 1)
    with pytest.raises(UsageError if kind == "usage" else InputError) as raised:
        select_sensors(survey(*topics), cameras, lidar, lidar_required)
    assert type(raised.value) is (UsageError if kind == "usage" else InputError)
    assert str(raised.value).startswith(f"log.mcap: {message}"), raised.value
    assert "image topics:" in str(raised.value), "the message lists what the log has"


def test_ped_annotates_own_images_are_not_cameras() -> None:
    from mcaptools.sensors import annotated_topics, derived_image

    made_for = {"/cam/image"} | annotated_topics(["/side/image/pedestrians/tracks"])
    assert derived_image("/cam/image/depth", made_for)
    assert derived_image("/cam/image/depth_color", made_for)
    assert derived_image("/side/image/depth", made_for)  # a sidecar: C itself is absent
    assert derived_image("/lidar/top/points/range_image", made_for)
    assert not derived_image("/cam/image", made_for)
    assert not derived_image("/other/depth", made_for)  # a depth camera of the robot's own
