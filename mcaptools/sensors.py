"""Which topics a run processes: the cameras, each with its calibration topic, and the LiDAR."""

from __future__ import annotations

from dataclasses import dataclass

from mcaptools.errors import InputError, UsageError
from mcaptools.io.read import LogSurvey
from mcaptools.names import DEPTH, DEPTH_COLOR, PEDESTRIANS, RANGE_IMAGE


@dataclass(frozen=True)
class Sensors:
    """The topics a run processes: each camera with its calibration topic (None: a camera-only
    log without calibration, for camera-only detection), and the LiDAR (None: none)."""

    cameras: dict[str, str | None]
    lidar: str | None


def select_sensors(
    survey: LogSurvey, cameras: tuple[str, ...], lidar: str | None, lidar_required: bool = True
) -> Sensors:
    """The camera and LiDAR topics to process; InputError listing what was found otherwise.

    Without `lidar_required` a log with no LiDAR is fine, and so are uncalibrated cameras
    when the log has no LiDAR to project, or when no camera has a calibration (then they are
    processed on the camera alone)."""
    scans = survey.topics_of_kind("scan")
    every_image = survey.topics_of_kind("image")
    made_for = set(every_image) | annotated_topics(survey.topics_of_kind("boxes"))
    images = [t for t in every_image if not derived_image(t, made_for)]
    calibrations = survey.topics_of_kind("calibration")
    found = (
        f"image topics: {_names(images)}; calibration topics: {_names(calibrations)}; "
        f"point-cloud topics: {_names(scans)}"
    )
    for topic in cameras:
        if topic not in every_image:
            raise UsageError(f"{survey.path}: --camera {topic} is not an image topic ({found})")
    camera_only = not lidar_required and not scans
    chosen: dict[str, str | None] = {}
    for topic in cameras or tuple(images):
        calib = calibration_topic(topic, images, calibrations)
        if calib is not None or camera_only:
            chosen[topic] = calib
        elif cameras and lidar_required:
            lack = f"camera {topic} has no calibration topic ({found})"
            raise InputError(f"{survey.path}: {lack}", f"{lack}, so no depth image can be made")
        elif cameras:
            chosen[topic] = None
    if not chosen and not lidar_required:
        chosen = dict.fromkeys(images)
    if not chosen:
        raise InputError(
            f"{survey.path}: no camera with a calibration ({found}); "
            "a camera needs CameraInfo or CameraCalibration beside its images",
            f"no camera has a calibration ({found}), so there is nothing to annotate",
        )
    if lidar is not None and lidar not in scans:
        raise UsageError(f"{survey.path}: --lidar {lidar} is not a point-cloud topic ({found})")
    if lidar is None:
        if len(scans) > 1:
            raise InputError(f"{survey.path}: several LiDARs; choose one with --lidar ({found})")
        if not scans and lidar_required:
            raise InputError(
                f"{survey.path}: no LiDAR ({found}); a run without a detector makes depth "
                "images only, and needs one",
                f"there is no LiDAR ({found}), which a run without a detector needs: it makes "
                "depth images only",
            )
        lidar = scans[0] if scans else None
    return Sensors(chosen, lidar)


def annotated_topics(boxes: list[str]) -> set[str]:
    """The camera topics C that boxes channels C/pedestrians/... annotate (present in a
    sidecar, whose cameras' own images are not)."""
    return {t.split(PEDESTRIANS + "/", 1)[0] for t in boxes if PEDESTRIANS + "/" in t}


def derived_image(topic: str, made_for: set[str]) -> bool:
    """Whether image topic `topic` is one ped-annotate made: C/depth or C/depth_color of a
    camera C in `made_for` (the log's image and annotated topics), or a range image. An
    annotated log's cameras are its input's, not its depth images (taken only when --camera
    names them)."""
    if topic.endswith(RANGE_IMAGE):
        return True
    return any(topic.endswith(m) and topic[: -len(m)] in made_for for m in (DEPTH, DEPTH_COLOR))


def _names(topics: list[str]) -> str:
    return ", ".join(topics) if topics else "none"


def calibration_topic(image: str, images: list[str], calibrations: list[str]) -> str | None:
    """The calibration topic in the image topic's namespace (the longest shared prefix)."""
    if len(images) == 1 and len(calibrations) == 1:
        return calibrations[0]
    best, best_len = None, 0
    for calib in calibrations:
        namespace = calib.rsplit("/", 1)[0]
        if image.startswith(namespace + "/") and len(namespace) > best_len:
            best, best_len = calib, len(namespace)
    return best
