"""`mcaptools convert kitti DIR OUT`: a KITTI raw drive or KITTI object folder -> a drive log.

Layouts (found automatically)
-----------------------------
* KITTI raw: `DIR/image_02/data/*.png` and `DIR/velodyne_points/data/*.bin`, with
  `calib_cam_to_cam.txt` and `calib_velo_to_cam.txt` in DIR, DIR/calib or the parent (date)
  folder. Calibration: P = P_rect_02, R = I, and lidar_to_camera = R_rect_00 @ [R|T]_velo_to_cam,
  static on /tf_static. Stamps: `image_02/timestamps.txt` and `velodyne_points/timestamps.txt`
  when present (one of them serves both sensors when the other is missing; the times are read
  as UTC), else 10 Hz by frame index from `FALLBACK_EPOCH_NS`.
* KITTI object: `DIR/training/{image_2,velodyne,calib,label_2}` or the same folders in DIR
  (label_2 optional). Each frame has its own calib file (P2, R0_rect, Tr_velo_to_cam: the
  frames come from different drives and days, and even differ in image size), so every
  frame gets its calibration message and its transform on /tf (not /tf_static, where a later
  frame's would replace an earlier one for the whole log), stamped with the frame's time,
  written just before the frame's scan and image at the same log time. The frames are not
  consecutive; they get 10 Hz stamps in folder order.

Frames and topics
-----------------
The root frame is the Velodyne's, "velodyne" (x forward, y left, z up); "camera_2" is its
child: the rectified camera frame of the KITTI rig (x right, y down, z forward, the axes of
rectified camera 0; P_rect_02's last column carries camera 2's 6 cm offset). Images on
`CAMERA_TOPIC`: KITTI's own PNG files, byte for byte (image_format "png", the default; 674 KB
for a 1242x375 frame, against 1.40 MB raw; "jpeg" and "raw" decode and re-encode them), with
a `CameraCalibration`/`CameraInfo` of the size in the PNG header on `CALIBRATION_TOPIC`,
scans (x, y, z, intensity = reflectance) on `LIDAR_TOPIC`.

Ground truth (object layout)
----------------------------
Every labelled frame gets a message on `TRUTH_TOPIC` (empty when it has no pedestrian):
one box per `Pedestrian` label (Person_sitting, Cyclist and DontCare are left out), the 2D
box as labelled, track_id 0 (object frames have no identities), range_m = z of the label's
location, the forward distance (z-depth, as the depth images measure it), and visibility =
`OCCLUSION_VISIBILITY[occluded] * (1 - truncated)`; occlusion 3 ("unknown") gives 0, which
the vocabulary reads as "not given".
"""

from __future__ import annotations

import calendar
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from mcaptools.convert import (
    FRAME_PERIOD_NS,
    ConvertSummary,
    ImageFile,
    ImageFormat,
    read_image_file,
    transform_from_matrix,
    write_image_file,
)
from mcaptools.errors import InputError, UsageError
from mcaptools.io.sensorlog import SensorLogWriter
from mcaptools.names import TF_STATIC_TOPIC, TF_TOPIC, TRUTH, LogEncoding
from mcaptools.types import (
    Boxes,
    BoxesMessage,
    BoxSource,
    CameraCalibration,
    FloatArray,
    LidarScan,
    Transform,
)
from mcaptools.units import NS_PER_S

CAMERA_FRAME = "camera_2"
LIDAR_FRAME = "velodyne"
CAMERA_TOPIC = "/camera/camera_2/image"
CALIBRATION_TOPIC = "/camera/camera_2/camera_info"
LIDAR_TOPIC = "/lidar/velodyne/points"
TRUTH_TOPIC = CAMERA_TOPIC + TRUTH

FALLBACK_EPOCH_NS = calendar.timegm((2011, 9, 26, 0, 0, 0)) * NS_PER_S
"""Start of the made-up 10 Hz clock: midnight UTC of KITTI's first raw recording day."""
PEDESTRIAN_TYPES = ("Pedestrian",)
OCCLUSION_VISIBILITY = {0: 1.0, 1: 0.7, 2: 0.4, 3: 0.0}
"""KITTI occlusion state (0 fully visible, 1 partly, 2 largely occluded, 3 unknown)."""
VELODYNE_FIELDS = 4  # x, y, z, reflectance, float32
PLUMB_BOB_ZEROS = 5  # rectified images: plumb_bob with zero distortion

RAW_CALIB_FILES = ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt")
EXPECTED = (
    "KITTI raw (image_02/data/*.png and velodyne_points/data/*.bin, with calib_cam_to_cam.txt "
    "and calib_velo_to_cam.txt in the folder, its calib/ or its parent) or KITTI object "
    "(image_2/, velodyne/, calib/ and optionally label_2/, in the folder or its training/)"
)


@dataclass(frozen=True)
class KittiCalibration:
    """One camera's calibration and the rigid lidar_to_camera (4, 4) that goes with it."""

    camera: CameraCalibration
    lidar_to_camera: FloatArray


@dataclass(frozen=True)
class KittiFrame:
    """One frame's files and stamps; `labels` only for labelled object frames."""

    index: int
    image: Path
    scan: Path | None
    image_stamp_ns: int
    scan_stamp_ns: int
    calibration_file: Path | None
    labels: Path | None = None


@dataclass(frozen=True)
class KittiSource:
    """A recognised KITTI folder: its frames and how to calibrate them."""

    layout: Literal["kitti-raw", "kitti-object"]
    folder: Path
    frames: list[KittiFrame]
    timestamps: str
    static_calibration: tuple[Path, Path] | None
    """(calib_cam_to_cam.txt, calib_velo_to_cam.txt) of a raw drive; None: per frame."""


def convert_kitti(
    src: Path | str,
    out: Path | str,
    encoding: str = "foxglove",
    *,
    image_format: ImageFormat = "png",
    max_frames: int | None = None,
) -> ConvertSummary:
    """Converts a KITTI raw or object folder `src` into the drive log `out`.

    `max_frames` keeps the first frames only (handy for quick looks and tests).
    """
    source = find_kitti(Path(src))
    if max_frames is not None:
        source = KittiSource(
            source.layout, source.folder, source.frames[:max_frames], source.timestamps,
            source.static_calibration,
        )  # fmt: skip
    with SensorLogWriter(out, _encoding(encoding)) as writer:
        return _write(source, writer, image_format)


def _encoding(encoding: str) -> LogEncoding:
    if encoding == "foxglove":
        return "foxglove"
    if encoding == "ros2":
        return "ros2"
    raise UsageError(f"unknown encoding {encoding!r}: use foxglove or ros2")


# -- finding the layout -------------------------------------------------------------------


def find_kitti(src: Path) -> KittiSource:
    """The KITTI layout in `src`; InputError naming the folder and what was expected."""
    if not src.is_dir():
        raise InputError(f"{src}: not a folder; expected {EXPECTED}")
    if (src / "image_02" / "data").is_dir() and (src / "velodyne_points" / "data").is_dir():
        return _raw_source(src)
    for root in (src / "training", src):
        if all((root / d).is_dir() for d in ("image_2", "velodyne", "calib")):
            return _object_source(root)
    found = ", ".join(sorted(p.name + ("/" if p.is_dir() else "") for p in src.iterdir()))
    raise InputError(f"{src}: not a KITTI folder; expected {EXPECTED}; found: {found or 'nothing'}")


def _indexed(folder: Path, suffix: str) -> dict[int, Path]:
    files: dict[int, Path] = {}
    for path in sorted(folder.glob(f"*{suffix}")):
        if path.stem.isdigit():
            files[int(path.stem)] = path
    return files


def _raw_source(src: Path) -> KittiSource:
    images = _indexed(src / "image_02" / "data", ".png")
    scans = _indexed(src / "velodyne_points" / "data", ".bin")
    if not images:
        raise InputError(
            f"{src / 'image_02' / 'data'}: no numbered .png images (0000000000.png, ...)"
        )
    cam_stamps = _read_optional_timestamps(src / "image_02" / "timestamps.txt", max(images))
    velo_stamps = _read_optional_timestamps(
        src / "velodyne_points" / "timestamps.txt", max(scans, default=0)
    )
    cam_stamps = cam_stamps or velo_stamps
    velo_stamps = velo_stamps or cam_stamps
    frames = [
        KittiFrame(
            index=i,
            image=path,
            scan=scans.get(i),
            image_stamp_ns=cam_stamps[i] if cam_stamps else _fallback_stamp(i),
            scan_stamp_ns=velo_stamps[i] if velo_stamps else _fallback_stamp(i),
            calibration_file=None,
        )
        for i, path in images.items()
    ]
    timestamps = "timestamps.txt" if cam_stamps else "10 Hz (no timestamps)"
    calib = (_find_raw_calib(src, RAW_CALIB_FILES[0]), _find_raw_calib(src, RAW_CALIB_FILES[1]))
    return KittiSource("kitti-raw", src, frames, timestamps, calib)


def _find_raw_calib(src: Path, name: str) -> Path:
    places = (src, src / "calib", src.parent)
    for folder in places:
        if (folder / name).is_file():
            return folder / name
    where = ", ".join(str(p) for p in places)
    raise InputError(
        f"{src}: KITTI raw drive without {name} (looked in {where}); add the day's calib files"
    )


def _object_source(root: Path) -> KittiSource:
    images = _indexed(root / "image_2", ".png")
    if not images:
        raise InputError(f"{root / 'image_2'}: no numbered .png images (000000.png, ...)")
    scans = _indexed(root / "velodyne", ".bin")
    labelled = (root / "label_2").is_dir()
    frames = []
    for position, (i, path) in enumerate(images.items()):
        stamp = _fallback_stamp(position)
        label = root / "label_2" / f"{path.stem}.txt"
        frames.append(
            KittiFrame(
                index=i,
                image=path,
                scan=scans.get(i),
                image_stamp_ns=stamp,
                scan_stamp_ns=stamp,
                calibration_file=root / "calib" / f"{path.stem}.txt",
                labels=label if labelled and label.is_file() else None,
            )
        )
    return KittiSource("kitti-object", root, frames, "10 Hz (no timestamps)", None)


def _fallback_stamp(position: int) -> int:
    return FALLBACK_EPOCH_NS + position * FRAME_PERIOD_NS


# -- timestamps ---------------------------------------------------------------------------


def _read_optional_timestamps(path: Path, max_index: int) -> list[int] | None:
    if not path.is_file():
        return None
    stamps = read_timestamps(path)
    if len(stamps) <= max_index:
        raise InputError(
            f"{path}: {len(stamps)} timestamps for frames up to {max_index}; "
            "the file must have one line per frame (remove it to use 10 Hz stamps)"
        )
    return stamps


def read_timestamps(path: Path) -> list[int]:
    """Nanosecond stamps of a KITTI timestamps.txt ("2011-09-26 13:02:25.964389445", as UTC)."""
    stamps = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if line.strip():
            stamps.append(_parse_stamp(line.strip(), path, number))
    return stamps


def _parse_stamp(text: str, path: Path, line: int) -> int:
    whole, _, fraction = text.partition(".")
    try:
        seconds = calendar.timegm(time.strptime(whole, "%Y-%m-%d %H:%M:%S"))
        if not fraction.isdigit() and fraction:
            raise ValueError(fraction)
        nanos = int((fraction + "000000000")[:9]) if fraction else 0
    except ValueError as err:
        raise InputError(
            f"{path}:{line}: {text!r} is not a KITTI timestamp like 2011-09-26 13:02:25.964389445"
        ) from err
    return seconds * NS_PER_S + nanos


# -- calibration --------------------------------------------------------------------------


def read_calib_file(path: Path) -> dict[str, FloatArray]:
    """The numeric entries of a KITTI calib file ("KEY: v1 v2 ..."); text entries are skipped."""
    try:
        text = path.read_text()
    except OSError as err:
        raise InputError(f"{path}: cannot read the calibration file: {err}") from err
    values: dict[str, FloatArray] = {}
    for line in text.splitlines():
        key, sep, rest = line.partition(":")
        if not sep:
            continue
        try:
            values[key.strip()] = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError:
            continue  # calib_time: 09-Jan-2012 13:57:47
    return values


def _entry(
    values: dict[str, FloatArray], key: str, shape: tuple[int, int], path: Path
) -> FloatArray:
    v = values.get(key)
    if v is None or v.size != shape[0] * shape[1]:
        got = "missing" if v is None else f"{v.size} numbers"
        raise InputError(f"{path}: {key} must have {shape[0] * shape[1]} numbers ({got})")
    return v.reshape(shape)


def _homogeneous(m: FloatArray) -> FloatArray:
    out = np.eye(4)
    out[: m.shape[0], : m.shape[1]] = m
    return out


def _camera(P: FloatArray, width: int, height: int) -> CameraCalibration:
    return CameraCalibration(
        frame_id=CAMERA_FRAME,
        width=width,
        height=height,
        K=P[:, :3].copy(),
        P=P.copy(),
        R=np.eye(3),
        D=np.zeros(PLUMB_BOB_ZEROS),
        distortion_model="plumb_bob",
    )


def raw_calibration(
    cam_to_cam: Path, velo_to_cam: Path, width: int, height: int
) -> KittiCalibration:
    """P = P_rect_02, lidar_to_camera = R_rect_00 @ [R|T] of a KITTI raw day's calib files."""
    cam = read_calib_file(cam_to_cam)
    velo = read_calib_file(velo_to_cam)
    rt = np.hstack([_entry(velo, "R", (3, 3), velo_to_cam), _entry(velo, "T", (3, 1), velo_to_cam)])
    T = _homogeneous(_entry(cam, "R_rect_00", (3, 3), cam_to_cam)) @ _homogeneous(rt)
    return KittiCalibration(_camera(_entry(cam, "P_rect_02", (3, 4), cam_to_cam), width, height), T)


def object_calibration(path: Path, width: int, height: int) -> KittiCalibration:
    """P = P2, lidar_to_camera = R0_rect @ Tr_velo_to_cam of a KITTI object frame's calib file."""
    values = read_calib_file(path)
    T = _homogeneous(_entry(values, "R0_rect", (3, 3), path)) @ _homogeneous(
        _entry(values, "Tr_velo_to_cam", (3, 4), path)
    )
    return KittiCalibration(_camera(_entry(values, "P2", (3, 4), path), width, height), T)


# -- labels -------------------------------------------------------------------------------


def read_pedestrian_labels(path: Path) -> Boxes:
    """The `Pedestrian` boxes of a KITTI label_2 file (see the module docstring)."""
    xyxy, range_m, visibility = [], [], []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split()
        if not fields or fields[0] not in PEDESTRIAN_TYPES:
            continue
        try:
            truncated, occluded = float(fields[1]), int(float(fields[2]))
            box = [float(v) for v in fields[4:8]]
            z = float(fields[13])
        except (ValueError, IndexError) as err:
            raise InputError(
                f"{path}:{number}: not a KITTI label line (type trunc occ alpha x1 y1 x2 y2 "
                f"h w l x y z ry): {line!r}"
            ) from err
        xyxy.append(box)
        range_m.append(z)
        share_inside = 1.0 - min(max(truncated, 0.0), 1.0)
        visibility.append(OCCLUSION_VISIBILITY.get(occluded, 0.0) * share_inside)
    n = len(xyxy)
    return Boxes.create(
        np.array(xyxy).reshape(n, 4),
        source=np.full(n, BoxSource.TRUTH),
        range_m=range_m,
        visibility=visibility,
    )


# -- reading frames -----------------------------------------------------------------------


def read_velodyne(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) and reflectance (N,) float32 of a KITTI .bin scan (non-finite dropped)."""
    data = np.fromfile(path, dtype="<f4")
    if data.size % VELODYNE_FIELDS:
        raise InputError(f"{path}: {data.size} floats is not N x 4 (x, y, z, reflectance)")
    data = data.reshape(-1, VELODYNE_FIELDS)
    data = data[np.isfinite(data).all(axis=1)]
    return np.ascontiguousarray(data[:, :3]), np.ascontiguousarray(data[:, 3])


# -- writing ------------------------------------------------------------------------------


@dataclass(frozen=True, order=True)
class _Message:
    """One message to write; sorted by log time, then `order` (calibration and transform
    before the scan, the image and its truth), then frame."""

    log_time_ns: int
    order: int
    position: int
    kind: str


_ORDER = {"tf_static": 0, "calibration": 1, "tf": 2, "scan": 3, "image": 4, "truth": 5}


def _schedule(source: KittiSource) -> list[_Message]:
    """Every message's log time and kind, without reading any file: memory holds one frame."""
    messages = []
    if source.static_calibration is not None:
        first = min(min(f.image_stamp_ns, f.scan_stamp_ns) for f in source.frames)
        messages.append(_Message(first, _ORDER["tf_static"], 0, "tf_static"))
    for position, frame in enumerate(source.frames):
        kinds = ["calibration", "image"]
        if source.static_calibration is None:
            kinds.append("tf")
        if frame.labels is not None:
            kinds.append("truth")
        for kind in kinds:
            messages.append(_Message(frame.image_stamp_ns, _ORDER[kind], position, kind))
        if frame.scan is not None:
            messages.append(_Message(frame.scan_stamp_ns, _ORDER["scan"], position, "scan"))
    return sorted(messages)


class _LogBuilder:
    """Writes the scheduled messages of one KITTI source, one method per kind."""

    def __init__(self, source: KittiSource, writer: SensorLogWriter, image_format: ImageFormat):
        self.source, self.writer, self.image_format = source, writer, image_format
        self.images = self.scans = self.pedestrians = 0
        self.topics: set[str] = set()
        self._cached: tuple[int, KittiCalibration] | None = None
        self._image: tuple[int, ImageFile] | None = None

    def write(self, message: _Message) -> None:
        handlers: dict[str, Callable[[int, KittiFrame, int], str]] = {
            "tf_static": self._write_tf_static,
            "tf": self._write_tf,
            "calibration": self._write_calibration,
            "scan": self._write_scan,
            "image": self._write_image,
            "truth": self._write_truth,
        }
        frame = self.source.frames[message.position]
        self.topics.add(handlers[message.kind](message.position, frame, message.log_time_ns))

    def calibration(self, position: int) -> KittiCalibration:
        """The frame's calibration: the day's for a raw drive, the frame's own for object."""
        raw = self.source.static_calibration
        if self._cached is not None and (raw is not None or self._cached[0] == position):
            return self._cached[1]
        frame = self.source.frames[position]
        image = self.image(position)
        width, height = image.width, image.height
        if raw is not None:
            calib = raw_calibration(*raw, width, height)
        else:
            path = frame.calibration_file
            if path is None or not path.is_file():
                raise InputError(f"{path}: missing; every KITTI object frame needs its calib file")
            calib = object_calibration(path, width, height)
        self._cached = (position, calib)
        return calib

    def image(self, position: int) -> ImageFile:
        """The frame's image file, read once for its calibration and its image message."""
        if self._image is None or self._image[0] != position:
            self._image = (position, read_image_file(self.source.frames[position].image))
        return self._image[1]

    def _transform(self, position: int, stamp_ns: int, static: bool) -> Transform:
        camera_to_lidar = np.asarray(
            np.linalg.inv(self.calibration(position).lidar_to_camera), np.float64
        )
        return transform_from_matrix(LIDAR_FRAME, CAMERA_FRAME, camera_to_lidar, stamp_ns, static)

    def _write_tf_static(self, position: int, frame: KittiFrame, stamp_ns: int) -> str:
        tf = self._transform(position, stamp_ns, static=True)
        self.writer.write_transforms(TF_STATIC_TOPIC, [tf], stamp_ns)
        return TF_STATIC_TOPIC

    def _write_tf(self, position: int, frame: KittiFrame, stamp_ns: int) -> str:
        tf = self._transform(position, stamp_ns, static=False)
        self.writer.write_transforms(TF_TOPIC, [tf], stamp_ns)
        return TF_TOPIC

    def _write_calibration(self, position: int, frame: KittiFrame, stamp_ns: int) -> str:
        camera = self.calibration(position).camera
        self.writer.write_calibration(CALIBRATION_TOPIC, camera, stamp_ns, stamp_ns)
        return CALIBRATION_TOPIC

    def _write_scan(self, position: int, frame: KittiFrame, stamp_ns: int) -> str:
        assert frame.scan is not None  # scheduled only for frames with a scan
        points, reflectance = read_velodyne(frame.scan)
        scan = LidarScan(LIDAR_TOPIC, LIDAR_FRAME, stamp_ns, stamp_ns, points, reflectance)
        self.writer.write_scan(scan)
        self.scans += 1
        return LIDAR_TOPIC

    def _write_image(self, position: int, frame: KittiFrame, stamp_ns: int) -> str:
        image = self.image(position)
        write_image_file(
            self.writer, image, CAMERA_TOPIC, CAMERA_FRAME, stamp_ns, self.image_format
        )
        self.images += 1
        return CAMERA_TOPIC

    def _write_truth(self, position: int, frame: KittiFrame, stamp_ns: int) -> str:
        assert frame.labels is not None  # scheduled only for labelled frames
        boxes = read_pedestrian_labels(frame.labels)
        self.writer.write_truth(BoxesMessage(TRUTH_TOPIC, CAMERA_FRAME, stamp_ns, stamp_ns, boxes))
        self.pedestrians += len(boxes)
        return TRUTH_TOPIC


def _write(
    source: KittiSource, writer: SensorLogWriter, image_format: ImageFormat
) -> ConvertSummary:
    builder = _LogBuilder(source, writer, image_format)
    for message in _schedule(source):
        builder.write(message)
    writer.add_metadata(
        "kitti",
        {"layout": source.layout, "source": source.folder.name, "frames": str(len(source.frames)),
         "timestamps": source.timestamps},
    )  # fmt: skip
    stamps = [s for f in source.frames for s in (f.image_stamp_ns, f.scan_stamp_ns)]
    return ConvertSummary(
        layout=source.layout,
        images=builder.images,
        scans=builder.scans,
        pedestrians=builder.pedestrians,
        topics=tuple(sorted(builder.topics)),
        first_stamp_ns=min(stamps, default=0),
        last_stamp_ns=max(stamps, default=0),
        timestamps=source.timestamps,
    )
