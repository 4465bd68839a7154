"""`mcaptools simulate`: a synthetic drive log with pedestrian ground truth, deterministic by seed.

The ego drives down a straight street with buildings, parked cars, oncoming traffic and
street-light poles; pedestrians 5 to 40 m ahead walk the sidewalks, cross (one from behind the
parked cars, one at a zebra crossing) and occlude one another. A front pinhole camera (KITTI's
by default: 1242x375, 81.4 degrees wide) renders the scene (z-buffer over analytic primitives)
and a 32-beam spinning LiDAR ray-casts the same geometry. The log holds,
in log-time order:

  /tf_static                          base_link -> camera_front, base_link -> lidar_top (once)
  /tf                                 odom -> base_link, the ego's pose at each scan's stamp
  /camera/<name>/image                images (raw rgb8, png or jpeg)
  /camera/<name>/camera_info          the calibration, with every image
  /camera/<name>/image/pedestrians/truth   truth boxes (track id, range, visibility)
  /lidar/<name>/points                x, y, z, intensity float32 in lidar_top

plus a metadata record "mcaptools.simulate" with the seed, lighting and whole configuration.
Camera and LiDAR stamps differ by a few milliseconds (a fixed offset plus jitter), each sensor
sees the world at its own stamp, and log times trail stamps by a small transport latency.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from mcaptools import __version__
from mcaptools.errors import UsageError
from mcaptools.names import BASE_FRAME, ODOM_FRAME, TF_STATIC_TOPIC, TF_TOPIC, TRUTH, LogEncoding
from mcaptools.sim.camera import CameraModel, RenderResult, render
from mcaptools.sim.geometry import Primitive
from mcaptools.sim.lidar import LidarModel, LidarReturns, cast_scan
from mcaptools.sim.lighting import lighting_model
from mcaptools.sim.materials import ground_albedo
from mcaptools.sim.pedestrian import PosedPedestrian
from mcaptools.sim.scene import StreetLayout, ego_position
from mcaptools.sim.truth import TruthConfig, truth_boxes
from mcaptools.sim.world import World, build_world
from mcaptools.types import (
    BoxesMessage,
    CameraCalibration,
    CameraFrame,
    FloatArray,
    LidarScan,
    Transform,
)
from mcaptools.units import NS_PER_MS, NS_PER_S

if TYPE_CHECKING:
    from mcaptools.io.sensorlog import SensorLogWriter

__all__ = ["SimConfig", "SimFrame", "SimSummary", "simulate_frames", "write_simulated_log"]

METADATA_NAME = "mcaptools.simulate"
#: Stamp of the log's start (2023-11-14T22:13:20Z); every stamp is an offset from it.
START_NS = 1_700_000_000_000_000_000
#: Above this rate one frame's messages could fall among the next frame's (see SensorTiming).
MAX_RATE_HZ = 100.0


@dataclass(frozen=True)
class SensorTiming:
    """Stamps and log times (milliseconds): the first frame comes `first_frame_ms` after the
    start; LiDAR stamps are `lidar_offset_ms` after the camera's nominal time; both jitter
    uniformly by up to `jitter_ms`; log times trail stamps by the sensor's latency."""

    first_frame_ms: float = 20.0
    lidar_offset_ms: float = 4.0
    jitter_ms: float = 3.0
    camera_latency_ms: float = 6.0
    lidar_latency_ms: float = 2.0


@dataclass(frozen=True)
class SimConfig:
    """Options of `mcaptools simulate` (see the module docstring for what is written)."""

    seed: int = 0
    frames: int = 40
    rate_hz: float = 10.0
    lighting: Literal["day", "dusk", "night"] = "day"
    encoding: LogEncoding = "foxglove"
    width: int = 1242
    height: int = 375
    pedestrians: int = 6
    image_format: Literal["raw", "png", "jpeg"] = "jpeg"
    jpeg_quality: int = 90
    """As drive-log cameras compress (OpenCV's default is 95: 1.6x the bytes at 1242x375)."""
    hfov_deg: float = 81.4
    ego_speed_mps: float = 6.0
    lidar_beams: int = 32
    lidar_azimuth_step_deg: float = 0.35
    lidar_range_noise_m: float = 0.02
    lidar_dropout: float = 0.03
    min_truth_visibility: float = 0.05
    camera_name: str = "front"
    lidar_name: str = "top"
    timing: SensorTiming = field(default_factory=SensorTiming)

    def __post_init__(self) -> None:
        checks = [
            (self.frames >= 1, f"frames must be at least 1, got {self.frames}"),
            (0 < self.rate_hz <= MAX_RATE_HZ, f"rate_hz must be in (0, {MAX_RATE_HZ}]"),
            (self.lighting in ("day", "dusk", "night"), f"unknown lighting {self.lighting!r}"),
            (self.encoding in ("foxglove", "ros2"), f"unknown encoding {self.encoding!r}"),
            (self.image_format in ("raw", "png", "jpeg"), f"bad format {self.image_format!r}"),
            (self.width >= 16 and self.height >= 16, "width and height must be at least 16"),
            (
                1 <= self.jpeg_quality <= 100,
                f"jpeg_quality must be in 1..100, got {self.jpeg_quality}",
            ),
            (self.pedestrians >= 0, f"pedestrians must be >= 0, got {self.pedestrians}"),
            (10.0 <= self.hfov_deg <= 150.0, f"hfov_deg must be in 10..150, got {self.hfov_deg}"),
            (self.lidar_beams >= 2, f"lidar_beams must be at least 2, got {self.lidar_beams}"),
            (0.05 <= self.lidar_azimuth_step_deg <= 5.0, "lidar_azimuth_step_deg: 0.05..5"),
            (0.0 <= self.lidar_dropout < 1.0, "lidar_dropout must be in [0, 1)"),
            (self.ego_speed_mps >= 0.0, "ego_speed_mps must be >= 0"),
        ]
        for ok, message in checks:
            if not ok:
                raise UsageError(f"simulate: {message}")

    @property
    def camera_topic(self) -> str:
        return f"/camera/{self.camera_name}/image"

    @property
    def calibration_topic(self) -> str:
        return f"/camera/{self.camera_name}/camera_info"

    @property
    def truth_topic(self) -> str:
        return self.camera_topic + TRUTH

    @property
    def lidar_topic(self) -> str:
        return f"/lidar/{self.lidar_name}/points"

    @property
    def camera_frame(self) -> str:
        return f"camera_{self.camera_name}"

    @property
    def lidar_frame(self) -> str:
        return f"lidar_{self.lidar_name}"


@dataclass(frozen=True)
class SimSummary:
    """What `write_simulated_log` wrote."""

    path: Path
    frames: int
    pedestrians: int
    truth_boxes: int
    bytes: int

    def __str__(self) -> str:
        return (
            f"{self.frames} frames, {self.pedestrians} pedestrians, {self.truth_boxes} truth "
            f"boxes, {self.bytes / 1e6:.2f} MB"
        )


@dataclass(frozen=True)
class SimFrame:
    """One simulated frame with the internals tests check against: the world, the primitives
    the camera saw (indexed by `rendered.primitive`), the camera's render (depth, id buffer),
    the posed pedestrians at the camera's and the LiDAR's stamps, the
    world poses of both sensors, and the LiDAR returns with the pedestrian each point hit."""

    index: int
    world: World
    camera_primitives: list[Primitive]
    image: CameraFrame
    scan: LidarScan
    truth: BoxesMessage
    rendered: RenderResult
    returns: LidarReturns
    pedestrians_camera: list[PosedPedestrian]
    pedestrians_lidar: list[PosedPedestrian]
    world_from_camera: FloatArray
    world_from_lidar: FloatArray


@dataclass(frozen=True)
class _Rig:
    camera: CameraModel
    lidar: LidarModel
    layout: StreetLayout


def _rig(config: SimConfig) -> _Rig:
    camera = CameraModel(width=config.width, height=config.height, hfov_deg=config.hfov_deg)
    lidar = LidarModel(
        beams=config.lidar_beams,
        azimuth_step_deg=config.lidar_azimuth_step_deg,
        range_noise_m=config.lidar_range_noise_m,
        dropout=config.lidar_dropout,
    )
    return _Rig(camera, lidar, StreetLayout(ego_speed_mps=config.ego_speed_mps))


def _world_from_base(t_s: float, layout: StreetLayout) -> FloatArray:
    m = np.eye(4)
    m[:3, 3] = ego_position(t_s, layout)
    return m


def _stamps(config: SimConfig, rng: np.random.Generator) -> tuple[list[int], list[int]]:
    """Camera and LiDAR stamps (ns) of every frame."""
    timing = config.timing
    period_ns = NS_PER_S / config.rate_hz
    nominal = START_NS + timing.first_frame_ms * NS_PER_MS + np.arange(config.frames) * period_ns
    jitter = timing.jitter_ms * NS_PER_MS
    cam = nominal + rng.uniform(-jitter, jitter, config.frames)
    lidar = (
        nominal + timing.lidar_offset_ms * NS_PER_MS + rng.uniform(-jitter, jitter, config.frames)
    )
    return [int(v) for v in np.round(cam)], [int(v) for v in np.round(lidar)]


def _seconds(stamp_ns: int) -> float:
    return (stamp_ns - START_NS) / NS_PER_S


def simulate_frames(config: SimConfig) -> Iterator[SimFrame]:
    """The simulated frames in order (nothing is written)."""
    seeds = np.random.SeedSequence(config.seed).spawn(3)
    rig = _rig(config)
    duration_s = config.timing.first_frame_ms / 1e3 + config.frames / config.rate_hz
    world = build_world(np.random.default_rng(seeds[0]), config.pedestrians, duration_s, rig.layout)
    cam_stamps, lidar_stamps = _stamps(config, np.random.default_rng(seeds[1]))
    frame_seeds = seeds[2].spawn(config.frames)
    for k in range(config.frames):
        yield _frame(config, rig, world, k, cam_stamps[k], lidar_stamps[k], frame_seeds[k])


def _frame(
    config: SimConfig,
    rig: _Rig,
    world: World,
    k: int,
    cam_ns: int,
    lidar_ns: int,
    seed: np.random.SeedSequence,
) -> SimFrame:
    cam_rng, lidar_rng = (np.random.default_rng(s) for s in seed.spawn(2))
    crosswalk = world.scene.crosswalk_x_m

    def ground(x: FloatArray, y: FloatArray) -> FloatArray:
        return ground_albedo(x, y, world.layout, crosswalk)

    t_cam = _seconds(cam_ns)
    base_cam = _world_from_base(t_cam, rig.layout)
    world_from_camera = base_cam @ rig.camera.base_from_camera()
    peds_cam = world.pedestrians_at(t_cam)
    cam_prims = [*world.scene.primitives, *world.traffic_at(t_cam)]
    cam_prims += [p for ped in peds_cam for p in ped.parts]
    lighting = lighting_model(config.lighting)
    rendered = render(rig.camera, world_from_camera, cam_prims, ground, lighting, base_cam, cam_rng)
    boxes = truth_boxes(
        peds_cam,
        rendered,
        rig.camera,
        world_from_camera,
        TruthConfig(min_visibility=config.min_truth_visibility),
    )
    cam_log_ns = cam_ns + int(config.timing.camera_latency_ms * NS_PER_MS)
    image = CameraFrame(config.camera_topic, config.camera_frame, cam_ns, cam_log_ns, rendered.rgb)
    truth = BoxesMessage(config.truth_topic, config.camera_frame, cam_ns, cam_log_ns, boxes)

    t_lidar = _seconds(lidar_ns)
    world_from_lidar = _world_from_base(t_lidar, rig.layout) @ rig.lidar.base_from_lidar()
    peds_lidar = world.pedestrians_at(t_lidar)
    prims = [*world.scene.primitives, *world.traffic_at(t_lidar)]
    prims += [p for ped in peds_lidar for p in ped.parts]
    returns = cast_scan(rig.lidar, world_from_lidar, prims, ground, lidar_rng)
    lidar_log_ns = lidar_ns + int(config.timing.lidar_latency_ms * NS_PER_MS)
    scan = LidarScan(
        config.lidar_topic,
        config.lidar_frame,
        lidar_ns,
        lidar_log_ns,
        returns.points,
        returns.intensity,
    )
    return SimFrame(
        k,
        world,
        cam_prims,
        image,
        scan,
        truth,
        rendered,
        returns,
        peds_cam,
        peds_lidar,
        world_from_camera,
        world_from_lidar,
    )


def static_transforms(config: SimConfig) -> list[Transform]:
    """base_link -> camera (optical frame) and base_link -> LiDAR, as written on /tf_static."""
    rig = _rig(config)
    out = []
    for child, m in (
        (config.camera_frame, rig.camera.base_from_camera()),
        (config.lidar_frame, rig.lidar.base_from_lidar()),
    ):
        out.append(
            Transform(
                parent_frame=BASE_FRAME,
                child_frame=child,
                stamp_ns=START_NS,
                translation=m[:3, 3].copy(),
                rotation=quaternion_xyzw(m[:3, :3]),
                static=True,
            )
        )
    return out


def odometry(frame: SimFrame, rig: _Rig) -> Transform:
    """odom -> base_link at the frame's scan stamp: the ego's pose in the street's frame."""
    base = frame.world_from_lidar @ np.linalg.inv(rig.lidar.base_from_lidar())
    return Transform(
        parent_frame=ODOM_FRAME,
        child_frame=BASE_FRAME,
        stamp_ns=frame.scan.stamp_ns,
        translation=np.asarray(np.round(base[:3, 3], 6), np.float64),
        rotation=quaternion_xyzw(base[:3, :3]),
    )


def quaternion_xyzw(rot: FloatArray) -> FloatArray:
    """(4,) unit quaternion x, y, z, w of a rotation matrix (3, 3), with w >= 0."""
    m = rot
    trace = float(np.trace(m))
    if trace > 0.0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i] = s / 4
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
    quat = np.array(q, dtype=np.float64)
    quat /= np.linalg.norm(quat)
    return quat if quat[3] >= 0 else -quat


def write_simulated_log(
    path: Path, config: SimConfig, frames: Iterable[SimFrame] | None = None
) -> SimSummary:
    """Simulate and write the log to `path`; returns what was written. `frames` (default:
    `simulate_frames(config)`) are the frames to write, e.g. frames a test has altered."""
    from mcaptools.io.sensorlog import SensorLogWriter

    rig = _rig(config)
    truth_count = written = 0
    with SensorLogWriter(path, config.encoding) as writer:
        writer.add_metadata(METADATA_NAME, _metadata(config))
        writer.write_transforms(TF_STATIC_TOPIC, static_transforms(config), START_NS)
        calib = rig.camera.calibration(config.camera_frame)
        for frame in simulate_frames(config) if frames is None else frames:
            truth_count += len(frame.truth.boxes)
            written += 1
            _write_frame(writer, frame, calib, config, rig)
    return SimSummary(
        path=Path(path),
        frames=written,
        pedestrians=config.pedestrians,
        truth_boxes=truth_count,
        bytes=Path(path).stat().st_size,
    )


def _write_frame(
    writer: SensorLogWriter,
    frame: SimFrame,
    calib: CameraCalibration,
    config: SimConfig,
    rig: _Rig,
) -> None:
    """The frame's messages in log-time order (a frame's log times never reach the next's)."""
    camera_first = frame.image.log_time_ns <= frame.scan.log_time_ns
    if not camera_first:
        _write_scan(writer, frame, rig)
    writer.write_image(frame.image, config.image_format, config.jpeg_quality)
    image = frame.image
    writer.write_calibration(config.calibration_topic, calib, image.stamp_ns, image.log_time_ns)
    writer.write_truth(frame.truth)
    if camera_first:
        _write_scan(writer, frame, rig)


def _write_scan(writer: SensorLogWriter, frame: SimFrame, rig: _Rig) -> None:
    """The scan, just after the ego's pose at its stamp (odom -> base_link on /tf)."""
    writer.write_transforms(TF_TOPIC, [odometry(frame, rig)], frame.scan.log_time_ns)
    writer.write_scan(frame.scan)


def _metadata(config: SimConfig) -> dict[str, str]:
    return {
        "seed": str(config.seed),
        "lighting": config.lighting,
        "encoding": config.encoding,
        "frames": str(config.frames),
        "version": __version__,
        "config": json.dumps(asdict(config), sort_keys=True),
    }
