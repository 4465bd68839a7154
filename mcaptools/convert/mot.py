"""`mcaptools convert mot DIR OUT`: one MOTChallenge sequence folder -> a camera-only drive log.

Layout
------
`DIR/seqinfo.ini` ([Sequence] frameRate, imWidth, imHeight; imDir, default img1; imExt,
default .jpg; seqLength, the full sequence's length), `DIR/<imDir>/000001.jpg, ...` (frames
numbered from 1; a folder may hold only the first frames of the sequence) and optionally
`DIR/gt/gt.txt` (test sequences have none: the log then has images only). One sequence per
call: a folder that holds sequence folders is refused with their names.

What is written
---------------
* Images on `CAMERA_TOPIC` (frame_id `CAMERA_FRAME`): the files' own JPEG (or PNG) bytes,
  passed through (`SensorLogWriter.write_compressed_image`). Frame k (from 1) is stamped
  `EPOCH_NS + (k - 1) / frameRate`; log time = stamp. No calibration, no LiDAR, no transforms.
* Truth on `TRUTH_TOPIC` (one message per image, empty when none): the gt rows of class 1
  (pedestrian) with flag 1 (evaluated), track_id = the gt id, visibility = the gt visibility
  column (MOT17's 0 "fully occluded" reads as "not given" in the vocabulary; evaluation does
  not filter on it, as MOTChallenge evaluates every class-1 flag-1 box), source TRUTH.
* Distractors on `IGNORE_TOPIC` (one message per image, empty when none): the rows of the
  classes MOTChallenge treats as distractors, `DISTRACTOR_CLASSES` (person on vehicle, static
  person, distractor, reflection; non-MOT vehicle too for MOT20), whatever their flag, with
  their gt ids. An evaluation removes the tracks matched to them and the boxes themselves
  (`mcaptools.eval.mot.pair_by_stamp(truth, tracks, ignore)`), as the MOTChallenge devkit
  (TrackEval) does. Everything else (vehicles, occluders, class-1 rows with flag 0) is left
  out: a track on them is a false positive there too.
  The simplest honest design: two plain PedestrianBoxes channels, no overloaded score or
  visibility convention, and a reader that knows nothing of MOT sees only pedestrians on
  the truth channel.

Coordinates: MOTChallenge boxes are (bb_left, bb_top, width, height) with the top-left pixel
at (1, 1) (MATLAB); the vocabulary puts the top-left corner of that pixel at (0, 0), so
x_min = bb_left - 1. A MOT export must add the 1 back.
"""

from __future__ import annotations

import calendar
import configparser
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mcaptools.convert import ConvertSummary, read_image_file
from mcaptools.errors import InputError, UsageError
from mcaptools.io.sensorlog import SensorLogWriter
from mcaptools.names import TRUTH, TRUTH_IGNORE, LogEncoding
from mcaptools.types import Boxes, BoxesMessage, BoxSource, FloatArray, IntArray
from mcaptools.units import NS_PER_S

CAMERA_FRAME = "camera_front"
CAMERA_TOPIC = "/camera/front/image"
TRUTH_TOPIC = CAMERA_TOPIC + TRUTH
IGNORE_TOPIC = CAMERA_TOPIC + TRUTH_IGNORE
EPOCH_NS = calendar.timegm((2016, 3, 1, 0, 0, 0)) * NS_PER_S
"""Start of the made-up clock: 2016-03-01 UTC (the month MOT16 was published); MOTChallenge
sequences carry no absolute times."""
MOT_ORIGIN_PX = 1.0
"""MOTChallenge's pixel coordinates start at 1 (see the module docstring)."""
PEDESTRIAN_CLASS = 1
DISTRACTOR_CLASSES = (2, 7, 8, 12)
"""person_on_vehicle, static_person, distractor, reflection (TrackEval's MOT17 list)."""
MOT20_DISTRACTOR_CLASSES = (*DISTRACTOR_CLASSES, 6)
"""MOT20 also counts non_mot_vehicle as a distractor."""
GT_COLUMNS = 9  # frame, id, bb_left, bb_top, width, height, flag, class, visibility
DET_COLUMNS = 7  # frame, id (-1), bb_left, bb_top, width, height, confidence (, x, y, z)
SEQINFO = "seqinfo.ini"
EXPECTED = (
    "a MOTChallenge sequence folder: seqinfo.ini (frameRate, imWidth, imHeight), img1/000001.jpg "
    "... and optionally gt/gt.txt"
)


@dataclass(frozen=True)
class SeqInfo:
    """The [Sequence] section of seqinfo.ini."""

    name: str
    frame_rate: float
    width: int
    height: int
    length: int
    image_dir: str
    image_ext: str

    def stamp_ns(self, frame: int) -> int:
        """The stamp of frame `frame` (numbered from 1)."""
        return EPOCH_NS + round((frame - 1) * NS_PER_S / self.frame_rate)


@dataclass(frozen=True)
class GtFrame:
    """One frame's ground truth: the evaluated pedestrians and the distractors."""

    truth: Boxes
    ignore: Boxes


@dataclass(frozen=True)
class MotSequence:
    """A recognised sequence folder: its info, its images by frame number, its gt file."""

    folder: Path
    info: SeqInfo
    images: dict[int, Path]
    gt: Path | None


def convert_mot(
    src: Path | str, out: Path | str, encoding: str = "foxglove", *, max_frames: int | None = None
) -> ConvertSummary:
    """Converts the MOTChallenge sequence folder `src` into the camera-only log `out`."""
    seq = find_sequence(Path(src))
    frames = sorted(seq.images)[:max_frames]
    gt = read_gt(seq.gt, _distractors(seq.info.name)) if seq.gt is not None else None
    with SensorLogWriter(out, _encoding(encoding)) as writer:
        pedestrians = 0
        for k in frames:
            _write_image(writer, seq, k)
            if gt is not None:
                pedestrians += _write_truth(writer, seq.info.stamp_ns(k), gt.get(k))
        writer.add_metadata("mot", _metadata(seq, frames, gt))
    topics = (CAMERA_TOPIC,) + ((IGNORE_TOPIC, TRUTH_TOPIC) if gt is not None else ())
    return ConvertSummary(
        layout="motchallenge",
        images=len(frames),
        scans=0,
        pedestrians=pedestrians,
        topics=tuple(sorted(topics)),
        first_stamp_ns=seq.info.stamp_ns(frames[0]),
        last_stamp_ns=seq.info.stamp_ns(frames[-1]),
        timestamps=f"{seq.info.frame_rate:g} Hz (seqinfo.ini frameRate)",
    )


def _encoding(encoding: str) -> LogEncoding:
    if encoding == "foxglove":
        return "foxglove"
    if encoding == "ros2":
        return "ros2"
    raise UsageError(f"unknown encoding {encoding!r}: use foxglove or ros2")


def _distractors(name: str) -> tuple[int, ...]:
    return MOT20_DISTRACTOR_CLASSES if name.upper().startswith("MOT20") else DISTRACTOR_CLASSES


# -- finding the sequence -----------------------------------------------------------------


def find_sequence(src: Path) -> MotSequence:
    """The sequence in `src`; InputError naming the folder (and the sequences in it, if any)."""
    if not src.is_dir():
        raise InputError(f"{src}: not a folder; expected {EXPECTED}")
    if not (src / SEQINFO).is_file():
        inside = sorted(p.name for p in src.iterdir() if (p / SEQINFO).is_file())
        if inside:
            raise InputError(
                f"{src} holds {len(inside)} MOTChallenge sequences ({', '.join(inside)}); "
                f"convert one per call, e.g. mcaptools convert mot {src / inside[0]} OUT.mcap"
            )
        found = ", ".join(sorted(p.name + ("/" if p.is_dir() else "") for p in src.iterdir()))
        raise InputError(f"{src}: no {SEQINFO}; expected {EXPECTED}; found: {found or 'nothing'}")
    info = read_seqinfo(src / SEQINFO)
    image_dir = src / info.image_dir
    images = {
        int(p.stem): p for p in sorted(image_dir.glob(f"*{info.image_ext}")) if p.stem.isdigit()
    }
    if not images:
        raise InputError(
            f"{image_dir}: no numbered {info.image_ext} images (000001{info.image_ext}, ...)"
        )
    gt = src / "gt" / "gt.txt"
    return MotSequence(src, info, images, gt if gt.is_file() else None)


def read_seqinfo(path: Path) -> SeqInfo:
    """seqinfo.ini's [Sequence]; InputError naming the file and the key that is missing."""
    parser = configparser.ConfigParser()
    try:
        parser.read_string(path.read_text())
        section = parser["Sequence"]
        rate = float(section["frameRate"])
        width, height = int(section["imWidth"]), int(section["imHeight"])
        length = int(section.get("seqLength", "0"))
    except (OSError, configparser.Error, KeyError, ValueError) as err:
        raise InputError(
            f"{path}: not a MOTChallenge seqinfo.ini ({err!r}); it needs a [Sequence] section "
            "with frameRate, imWidth and imHeight"
        ) from err
    if rate <= 0 or width <= 0 or height <= 0:
        raise InputError(f"{path}: frameRate, imWidth and imHeight must be positive")
    return SeqInfo(
        name=section.get("name", path.parent.name),
        frame_rate=rate,
        width=width,
        height=height,
        length=length,
        image_dir=section.get("imDir", "img1"),
        image_ext=section.get("imExt", ".jpg"),
    )


# -- gt.txt and det.txt -------------------------------------------------------------------


def _read_table(path: Path, columns: int, what: str) -> FloatArray:
    """The comma-separated numbers of `path` as an (N, columns) array (extra columns cut)."""
    rows: list[list[float]] = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        fields = line.split(",")
        try:
            if len(fields) < columns:
                raise ValueError(f"{len(fields)} columns")
            rows.append([float(v) for v in fields[:columns]])
        except ValueError as err:
            raise InputError(
                f"{path}:{number}: not a MOTChallenge {what} line ({err}): {line!r}"
            ) from err
    return np.array(rows, np.float64).reshape(-1, columns)


def _xyxy(table: FloatArray) -> FloatArray:
    left_top = table[:, 2:4] - MOT_ORIGIN_PX
    return np.hstack([left_top, left_top + table[:, 4:6]])


def _by_frame(table: FloatArray, boxes: Boxes) -> dict[int, Boxes]:
    frames = table[:, 0].astype(np.int64)
    return {int(k): boxes.take(frames == k) for k in np.unique(frames)}


def read_gt(
    path: Path, distractor_classes: tuple[int, ...] = DISTRACTOR_CLASSES
) -> dict[int, GtFrame]:
    """gt.txt by frame number: class-1 flag-1 rows as truth, distractor classes as ignore."""
    table = _read_table(path, GT_COLUMNS, "gt.txt (frame,id,x,y,w,h,flag,class,visibility)")
    ids: IntArray = table[:, 1].astype(np.int64)
    cls = table[:, 7].astype(np.int64)
    boxes = Boxes.create(
        _xyxy(table),
        track_id=ids,
        source=np.full(len(table), BoxSource.TRUTH),
        visibility=np.clip(table[:, 8], 0.0, 1.0),
    )
    truth_rows = (cls == PEDESTRIAN_CLASS) & (table[:, 6] != 0)
    ignore_rows = np.isin(cls, distractor_classes)
    truth = _by_frame(table[truth_rows], boxes.take(truth_rows))
    ignore = _by_frame(table[ignore_rows], boxes.take(ignore_rows))
    return {
        k: GtFrame(truth.get(k, Boxes.empty()), ignore.get(k, Boxes.empty()))
        for k in sorted(set(truth) | set(ignore))
    }


def read_detections(path: Path) -> dict[int, Boxes]:
    """det.txt (public detections) by frame number: boxes with their confidence as score.

    The confidences are the detector's own (MOT17's FRCNN, DPM and SDP differ in scale)."""
    table = _read_table(path, DET_COLUMNS, "det.txt (frame,id,x,y,w,h,confidence)")
    return _by_frame(table, Boxes.create(_xyxy(table), score=table[:, 6]))


# -- writing ------------------------------------------------------------------------------


def _write_image(writer: SensorLogWriter, seq: MotSequence, k: int) -> None:
    image = read_image_file(seq.images[k])
    if image.fmt is None:
        raise InputError(f"{image.path}: neither JPEG nor PNG; MOTChallenge images are JPEG")
    if (image.width, image.height) != (seq.info.width, seq.info.height):
        raise InputError(
            f"{image.path}: {image.width}x{image.height}, but {seq.folder / SEQINFO} says "
            f"{seq.info.width}x{seq.info.height}; fix seqinfo.ini or the image"
        )
    stamp = seq.info.stamp_ns(k)
    writer.write_compressed_image(CAMERA_TOPIC, CAMERA_FRAME, stamp, stamp, image.fmt, image.data)


def _write_truth(writer: SensorLogWriter, stamp_ns: int, frame: GtFrame | None) -> int:
    frame = frame or GtFrame(Boxes.empty(), Boxes.empty())
    for topic, boxes in ((TRUTH_TOPIC, frame.truth), (IGNORE_TOPIC, frame.ignore)):
        writer.write_truth(BoxesMessage(topic, CAMERA_FRAME, stamp_ns, stamp_ns, boxes))
    return len(frame.truth)


def _metadata(seq: MotSequence, frames: list[int], gt: dict[int, GtFrame] | None) -> dict[str, str]:
    info = seq.info
    beyond = [k for k in (gt or {}) if k not in seq.images]
    return {
        "sequence": info.name,
        "frame_rate": f"{info.frame_rate:g}",
        "sequence_length": str(info.length),
        "frames": str(len(frames)),
        "first_frame": str(frames[0]),
        "width": str(info.width),
        "height": str(info.height),
        "gt": "gt/gt.txt" if gt is not None else "none",
        "gt_frames_without_image": str(len(beyond)),
        "truth_topic": TRUTH_TOPIC if gt is not None else "",
        "ignore_topic": IGNORE_TOPIC if gt is not None else "",
    }
