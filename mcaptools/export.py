"""`mcaptools export OUT.mcap --format mot|coco`: a boxes channel of a log as MOTChallenge txt
or COCO json.

Which boxes: the channel `C/pedestrians/<channel>` (tracks, detections or truth) of each camera
C (an image topic) that has one, or the cameras `--camera` names.

Frames: a camera's images in stamp order, numbered from 1 (MOTChallenge's convention); a log
without the camera's images (a sidecar) numbers the boxes messages' own stamps instead. A boxes
message whose stamp is no image's is left out and counted (`ExportSummary.unmatched`).

MOTChallenge txt: one line per box, `frame,id,bb_left,bb_top,width,height,conf,-1,-1,-1`,
with the top-left pixel at (1, 1) (the inverse of `mcaptools convert mot`, which subtracts
`MOT_ORIGIN_PX`); id = the track id (detections: -1, as det.txt has it); conf = the score
(truth: 1). One file per camera: `--output` is the file for one camera, a folder (one
`<camera topic>.txt` per camera) for several.

COCO json: `images` (id, file_name `<camera topic>/<frame:06d>.jpg`, width, height, frame,
camera, stamp_ns), `annotations` (id, image_id, category_id 1, bbox [x, y, w, h] with (0, 0)
the top-left corner of the image, area = w * h, iscrowd 0, score for detections and tracks,
track_id when set), `categories` [{id 1, person}]; one file for all cameras.

Image sizes come from each image's header, or the camera's calibration when the log has no
images of it. Every file is written atomically.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from mcaptools.convert.mot import MOT_ORIGIN_PX
from mcaptools.errors import InputError, UsageError
from mcaptools.io.atomic import atomic_path
from mcaptools.io.read import LogReader, LogSurvey, RawMessage
from mcaptools.types import BoxesMessage, ImageHeader

Format = Literal["mot", "coco"]
Channel = Literal["tracks", "detections", "truth"]
FORMATS: tuple[Format, ...] = ("mot", "coco")
CHANNELS: tuple[Channel, ...] = ("tracks", "detections", "truth")
BOXES_NAMESPACE = "pedestrians"
PERSON_CATEGORY = 1
NO_ID = -1
"""MOTChallenge's id of a box that belongs to no track (det.txt)."""
UNUSED = "-1,-1,-1"
"""The world x, y, z columns MOTChallenge 2D files leave at -1."""
TRUTH_CONFIDENCE = 1.0
DECIMALS = 2
"""Pixel coordinates are written to 1/100 pixel (boxes travel as float32)."""
SCORE_DECIMALS = 4
FILE_NAME_DIGITS = 6


@dataclass(frozen=True)
class Frame:
    """One image of a camera: its number (from 1), stamp and size."""

    number: int
    stamp_ns: int
    width: int
    height: int


@dataclass
class CameraBoxes:
    """A camera's frames and its boxes messages keyed by stamp."""

    camera: str
    topic: str
    frames: list[Frame] = field(default_factory=list)
    boxes: dict[int, BoxesMessage] = field(default_factory=dict)
    unmatched: int = 0


@dataclass(frozen=True)
class ExportSummary:
    """What an export wrote."""

    paths: tuple[Path, ...]
    cameras: tuple[str, ...]
    frames: int
    boxes: int
    unmatched: int

    def __str__(self) -> str:
        left = f"; {self.unmatched} boxes messages with no image left out" if self.unmatched else ""
        return (
            f"{self.boxes} boxes on {self.frames} frames of {len(self.cameras)} camera(s) "
            f"({', '.join(self.cameras)}) -> {', '.join(str(p) for p in self.paths)}{left}"
        )


def export_log(
    log: Path | str,
    fmt: str,
    channel: str = "tracks",
    cameras: tuple[str, ...] = (),
    output: Path | str | None = None,
) -> ExportSummary:
    """Exports the `channel` boxes of `log` as `fmt` to `output` (default beside the log)."""
    log = Path(log)
    fmt_, channel_ = _choice(fmt, FORMATS, "--format"), _choice(channel, CHANNELS, "--channel")
    reader = LogReader(log)
    survey = reader.survey()
    chosen = _select(survey, channel_, cameras)
    _read(reader, survey, chosen)
    out = Path(output) if output is not None else _default_output(log, fmt_, channel_, chosen)
    if fmt_ == "mot":
        paths = _write_mot(chosen, channel_, out, log)
    else:
        paths = (_write_coco(chosen, channel_, out, log),)
    return ExportSummary(
        paths=paths,
        cameras=tuple(c.camera for c in chosen),
        frames=sum(len(c.frames) for c in chosen),
        boxes=sum(len(m.boxes) for c in chosen for m in _matched(c)),
        unmatched=sum(c.unmatched for c in chosen),
    )


def _choice(value: str, allowed: tuple[Any, ...], option: str) -> Any:
    if value not in allowed:
        raise UsageError(f"{option} {value!r}: use one of {', '.join(allowed)}")
    return value


# -- choosing the channels ------------------------------------------------------------------


def boxes_topic(camera: str, channel: str) -> str:
    """The topic of a camera's boxes channel."""
    return f"{camera}/{BOXES_NAMESPACE}/{channel}"


def _select(survey: LogSurvey, channel: Channel, cameras: tuple[str, ...]) -> list[CameraBoxes]:
    boxes = survey.topics_of_kind("boxes")
    suffix = f"/{BOXES_NAMESPACE}/{channel}"
    found = f"boxes channels found: {', '.join(sorted(set(boxes))) or 'none'}"
    if cameras:
        for camera in cameras:
            if boxes_topic(camera, channel) not in boxes:
                raise InputError(
                    f"{survey.path}: no {boxes_topic(camera, channel)} channel for --camera "
                    f"{camera} ({found}); pick another --channel or --camera"
                )
        names = list(cameras)
    else:
        names = sorted({t[: -len(suffix)] for t in boxes if t.endswith(suffix)})
    if not names:
        hint = "run ped-annotate first" if channel != "truth" else "this log carries no truth"
        raise InputError(f"{survey.path}: no C{suffix} channel ({found}); {hint}")
    return [CameraBoxes(name, boxes_topic(name, channel)) for name in names]


# -- reading --------------------------------------------------------------------------------


def _read(reader: LogReader, survey: LogSurvey, chosen: list[CameraBoxes]) -> None:
    by_camera = {c.camera: c for c in chosen}
    by_topic = {c.topic: c for c in chosen}
    headers: dict[str, list[ImageHeader]] = {c.camera: [] for c in chosen}
    for item in reader.stream():
        if not isinstance(item, RawMessage):
            continue
        info = reader.channel(item.channel_id)
        if info is None:
            continue
        if info.topic in by_camera:
            header = reader.decode_header(item)
            if header is not None:
                headers[info.topic].append(header)
        elif info.topic in by_topic:
            decoded = reader.decode(item)
            if isinstance(decoded, BoxesMessage):
                by_topic[info.topic].boxes[decoded.stamp_ns] = decoded
    for camera in chosen:
        _number_frames(camera, headers[camera.camera], survey)


def _number_frames(camera: CameraBoxes, headers: list[ImageHeader], survey: LogSurvey) -> None:
    sizes = {h.stamp_ns: (h.width, h.height) for h in headers}
    if not sizes:  # no images of the camera in this log: one frame per boxes message
        size = _calibrated_size(camera, survey)
        sizes = dict.fromkeys(camera.boxes, size)
    camera.frames = [
        Frame(k, stamp, *sizes[stamp]) for k, stamp in enumerate(sorted(sizes), start=1)
    ]
    camera.unmatched = sum(1 for stamp in camera.boxes if stamp not in sizes)


def _calibrated_size(camera: CameraBoxes, survey: LogSurvey) -> tuple[int, int]:
    frame_ids = {m.frame_id for m in camera.boxes.values()}
    namespace = camera.camera.rsplit("/", 1)[0]
    for topic, calib in sorted(survey.calibrations.items()):
        if calib.frame_id in frame_ids or topic.startswith(namespace + "/"):
            return calib.width, calib.height
    raise InputError(
        f"{survey.path}: no images of {camera.camera} and no calibration for it: the image "
        "sizes are unknown; export from the full log rather than a sidecar"
    )


def _matched(camera: CameraBoxes) -> Iterator[BoxesMessage]:
    for frame in camera.frames:
        message = camera.boxes.get(frame.stamp_ns)
        if message is not None:
            yield message


# -- writing --------------------------------------------------------------------------------


def _file_stem(camera: str) -> str:
    return camera.strip("/").replace("/", "_") or "camera"


def _default_output(log: Path, fmt: Format, channel: Channel, chosen: list[CameraBoxes]) -> Path:
    stem = log.with_suffix("").name
    if fmt == "coco":
        return log.with_name(f"{stem}_{channel}.json")
    if len(chosen) == 1:
        return log.with_name(f"{stem}_{channel}.txt")
    return log.with_name(f"{stem}_{channel}_mot")


def _num(value: float, decimals: int = DECIMALS) -> str:
    """A number as MOTChallenge files write it: no trailing zeros, integers bare."""
    text = f"{value:.{decimals}f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def mot_lines(camera: CameraBoxes, channel: Channel) -> list[str]:
    """The MOTChallenge lines of one camera's boxes, frame by frame."""
    lines = []
    for frame in camera.frames:
        message = camera.boxes.get(frame.stamp_ns)
        if message is None:
            continue
        b = message.boxes
        for i in range(len(b)):
            x0, y0, x1, y1 = (float(v) for v in b.xyxy[i])
            ident = NO_ID if channel == "detections" else int(b.track_id[i])
            conf = TRUTH_CONFIDENCE if channel == "truth" else float(b.score[i])
            fields = [
                str(frame.number),
                str(ident),
                _num(x0 + MOT_ORIGIN_PX),
                _num(y0 + MOT_ORIGIN_PX),
                _num(x1 - x0),
                _num(y1 - y0),
                _num(conf, SCORE_DECIMALS),
                UNUSED,
            ]
            lines.append(",".join(fields))
    return lines


def _write_text(path: Path, text: str, log: Path) -> Path:
    with atomic_path(path, (log,)) as tmp:
        tmp.write_text(text)
    return path


def _mot_text(camera: CameraBoxes, channel: Channel) -> str:
    return "".join(f"{line}\n" for line in mot_lines(camera, channel))


def _write_mot(
    chosen: list[CameraBoxes], channel: Channel, out: Path, log: Path
) -> tuple[Path, ...]:
    if len(chosen) == 1:
        return (_write_text(out, _mot_text(chosen[0], channel), log),)
    if out.exists() and not out.is_dir():
        raise UsageError(
            f"{out}: a file, but {len(chosen)} cameras need a folder for --output "
            f"(one .txt per camera), or pick one with --camera"
        )
    out.mkdir(exist_ok=True)
    return tuple(
        _write_text(out / f"{_file_stem(c.camera)}.txt", _mot_text(c, channel), log) for c in chosen
    )


def _file_name(camera: str, frame: int) -> str:
    return f"{_file_stem(camera)}/{frame:0{FILE_NAME_DIGITS}d}.jpg"


def coco_document(chosen: list[CameraBoxes], channel: Channel, log: Path) -> dict[str, Any]:
    """The COCO dict of the chosen cameras' boxes (image and annotation ids from 1)."""
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    for camera in chosen:
        for frame in camera.frames:
            image_id = len(images) + 1
            images.append(
                {
                    "id": image_id,
                    "file_name": _file_name(camera.camera, frame.number),
                    "width": frame.width,
                    "height": frame.height,
                    "frame": frame.number,
                    "camera": camera.camera,
                    "stamp_ns": frame.stamp_ns,
                }
            )
            message = camera.boxes.get(frame.stamp_ns)
            if message is not None:
                annotations.extend(_annotations(message, image_id, len(annotations), channel))
    return {
        "info": {"description": f"{log.name} {channel}", "source": str(log)},
        "images": images,
        "annotations": annotations,
        "categories": [{"id": PERSON_CATEGORY, "name": "person", "supercategory": "person"}],
    }


def _annotations(
    message: BoxesMessage, image_id: int, before: int, channel: Channel
) -> list[dict[str, Any]]:
    out = []
    b = message.boxes
    for i in range(len(b)):
        x0, y0, x1, y1 = (round(float(v), DECIMALS) for v in b.xyxy[i])
        w, h = round(x1 - x0, DECIMALS), round(y1 - y0, DECIMALS)
        ann: dict[str, Any] = {
            "id": before + i + 1,
            "image_id": image_id,
            "category_id": PERSON_CATEGORY,
            "bbox": [x0, y0, w, h],
            "area": round(w * h, 2 * DECIMALS),
            "iscrowd": 0,
        }
        if channel != "truth":
            ann["score"] = round(float(b.score[i]), SCORE_DECIMALS)
        if int(b.track_id[i]) > 0:
            ann["track_id"] = int(b.track_id[i])
        out.append(ann)
    return out


def _write_coco(chosen: list[CameraBoxes], channel: Channel, out: Path, log: Path) -> Path:
    return _write_text(out, json.dumps(coco_document(chosen, channel, log), indent=1) + "\n", log)
