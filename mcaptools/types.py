"""The vocabulary that moves between stages: plain frozen dataclasses over numpy arrays.

Conventions: times are integer nanoseconds (`*_ns`), lengths metres (`*_m`), images are
(H, W, 3) uint8 RGB, point clouds (N, 3) float32 in their sensor frame, boxes (N, 4)
float64 [x_min, y_min, x_max, y_max] in pixels with (0, 0) at the top-left corner of the
top-left pixel.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]
UInt8Array = npt.NDArray[np.uint8]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


class BoxSource(IntEnum):
    """Where a box came from; values match `mcaptools.PedestrianBox.Source`."""

    UNKNOWN = 0
    RGB = 1
    DEPTH = 2
    FUSED = 3
    PREDICTED = 4
    TRUTH = 5


@dataclass(frozen=True)
class CameraCalibration:
    """Pinhole calibration of one camera (ROS CameraInfo / foxglove.CameraCalibration).

    `K` (3, 3) intrinsics, `D` distortion coefficients, `R` (3, 3) rectification,
    `P` (3, 4) projection of rectified points. Projection in this package uses `P`
    (rectified images, as KITTI and most drive logs publish) and ignores `D`.
    """

    frame_id: str
    width: int
    height: int
    K: FloatArray
    P: FloatArray
    R: FloatArray = field(default_factory=lambda: np.eye(3))
    D: FloatArray = field(default_factory=lambda: np.zeros(0))
    distortion_model: str = ""


@dataclass(frozen=True)
class CameraFrame:
    """One decoded camera image. `stamp_ns` is the header stamp, `log_time_ns` the MCAP log time."""

    topic: str
    frame_id: str
    stamp_ns: int
    log_time_ns: int
    rgb: UInt8Array


@dataclass(frozen=True)
class ImageHeader:
    """A camera message without its pixels: what runs that never look at the image need
    (decoding a 1242x375 PNG costs ~10 ms; its header a few microseconds)."""

    topic: str
    frame_id: str
    stamp_ns: int
    log_time_ns: int
    width: int
    height: int


@dataclass(frozen=True)
class LidarScan:
    """One decoded LiDAR scan: `points` (N, 3) float32 x, y, z in `frame_id`, finite only."""

    topic: str
    frame_id: str
    stamp_ns: int
    log_time_ns: int
    points: Float32Array
    intensity: Float32Array | None = None


@dataclass(frozen=True)
class Transform:
    """A rigid transform that maps points in `child_frame` into `parent_frame`.

    `translation` (3,) metres, `rotation` (4,) unit quaternion x, y, z, w.
    """

    parent_frame: str
    child_frame: str
    stamp_ns: int
    translation: FloatArray
    rotation: FloatArray
    static: bool = False

    def matrix(self) -> FloatArray:
        """The (4, 4) homogeneous matrix child -> parent."""
        x, y, z, w = (float(v) for v in self.rotation)
        n = x * x + y * y + z * z + w * w
        s = 2.0 / n if n > 0 else 0.0
        m = np.eye(4)
        m[:3, :3] = [
            [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
            [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
            [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
        ]
        m[:3, 3] = self.translation
        return m


@dataclass(frozen=True)
class Boxes:
    """Pedestrian boxes of one image as a struct of arrays (all of length N).

    `xyxy` (N, 4) pixels, `score` (N,), `track_id` (N,) (0 = none), `source` (N,) BoxSource
    values, `range_m` (N,) (0 = unknown), `visibility` (N,) (truth only; 0 = not given).
    """

    xyxy: FloatArray
    score: FloatArray
    track_id: IntArray
    source: IntArray
    range_m: FloatArray
    visibility: FloatArray

    def __post_init__(self) -> None:
        n = len(self.xyxy)
        if self.xyxy.shape != (n, 4):
            raise ValueError(f"Boxes.xyxy must have shape (N, 4), got {self.xyxy.shape}")
        for name in ("score", "track_id", "source", "range_m", "visibility"):
            if getattr(self, name).shape != (n,):
                raise ValueError(
                    f"Boxes.{name} must have shape ({n},), got {getattr(self, name).shape}"
                )

    def __len__(self) -> int:
        return len(self.xyxy)

    def take(self, which: npt.ArrayLike) -> Boxes:
        """The boxes selected by an index array or a boolean mask."""
        idx = np.asarray(which)
        return Boxes(
            self.xyxy[idx].reshape(-1, 4),
            self.score[idx],
            self.track_id[idx],
            self.source[idx],
            self.range_m[idx],
            self.visibility[idx],
        )

    def with_columns(self, **columns: npt.ArrayLike) -> Boxes:
        """A copy with some columns replaced (a scalar fills the column)."""
        values = {
            name: getattr(self, name)
            for name in ("xyxy", "score", "track_id", "source", "range_m", "visibility")
        }
        for name, value in columns.items():
            if name not in values:
                raise ValueError(f"Boxes has no column {name!r}")
            values[name] = np.broadcast_to(
                np.asarray(value, values[name].dtype), values[name].shape
            ).copy()
        return Boxes(**values)

    @staticmethod
    def concat(parts: list[Boxes]) -> Boxes:
        if not parts:
            return Boxes.empty()
        return Boxes(
            *(
                np.concatenate([getattr(p, name) for p in parts])
                for name in ("xyxy", "score", "track_id", "source", "range_m", "visibility")
            )
        )

    @staticmethod
    def empty() -> Boxes:
        return Boxes.create(np.zeros((0, 4)))

    @staticmethod
    def create(
        xyxy: npt.ArrayLike,
        score: npt.ArrayLike | None = None,
        track_id: npt.ArrayLike | None = None,
        source: npt.ArrayLike | None = None,
        range_m: npt.ArrayLike | None = None,
        visibility: npt.ArrayLike | None = None,
    ) -> Boxes:
        """Boxes from array-likes; missing columns default to score 1, no id, UNKNOWN, 0."""
        b = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
        n = len(b)

        def floats(v: npt.ArrayLike | None, fill: float) -> FloatArray:
            return np.full(n, fill) if v is None else np.asarray(v, np.float64).reshape(n)

        def ints(v: npt.ArrayLike | None, fill: int) -> IntArray:
            return np.full(n, fill, np.int64) if v is None else np.asarray(v, np.int64).reshape(n)

        return Boxes(
            xyxy=b,
            score=floats(score, 1.0),
            track_id=ints(track_id, 0),
            source=ints(source, BoxSource.UNKNOWN),
            range_m=floats(range_m, 0.0),
            visibility=floats(visibility, 0.0),
        )


@dataclass(frozen=True)
class SceneCube:
    """One cube of a 3D scene message: `centre` and `size` (3,) metres in `frame_id`, its
    entity id and label (ped-annotate's /pedestrians/scene: a tracked pedestrian)."""

    entity_id: str
    frame_id: str
    centre: FloatArray
    size: FloatArray
    label: str


@dataclass(frozen=True)
class SceneMessage:
    """The cubes of one foxglove.SceneUpdate or visualization_msgs/msg/MarkerArray."""

    topic: str
    stamp_ns: int
    log_time_ns: int
    cubes: list[SceneCube]


@dataclass(frozen=True)
class BoxesMessage:
    """Boxes of one image with the image's identity (one `mcaptools.PedestrianBoxes`)."""

    topic: str
    frame_id: str
    stamp_ns: int
    log_time_ns: int
    boxes: Boxes
