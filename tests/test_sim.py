"""`mcaptools simulate`: determinism, ground truth against the rendered and ray-cast geometry,
lighting, timing, and logs that the project's decoders read back."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from mcaptools.errors import UsageError
from mcaptools.io.decode import decoder_for
from mcaptools.sim import (
    METADATA_NAME,
    START_NS,
    SimConfig,
    SimFrame,
    quaternion_xyzw,
    simulate_frames,
    static_transforms,
    write_simulated_log,
)
from mcaptools.sim.camera import GROUND_INDEX, CameraModel, RenderResult, render
from mcaptools.sim.geometry import Material, Shape, intersect, make_primitive, rotation_z
from mcaptools.sim.lidar import GROUND_HIT
from mcaptools.sim.lighting import lighting_model
from mcaptools.sim.pedestrian import (
    Behaviour,
    BodyDims,
    GaitConfig,
    PedestrianPlan,
    PosedPedestrian,
    pose_pedestrian,
    random_appearance,
)
from mcaptools.sim.truth import ellipsoid_extent, pedestrian_box
from mcaptools.types import Transform

SMALL = {"width": 160, "height": 90}
#: A truth box edge may sit at most this far (pixels) from the rendered pixels' extent.
BOX_TOLERANCE_PX = 1.0
CAR_MATERIALS = {Material.CAR_BODY, Material.CAR_CABIN, Material.TIRE}


@pytest.fixture(scope="module")
def day_frames() -> list[SimFrame]:
    """Ten frames spread over four seconds of the default street (1242x375); seed 1 has
    pedestrians in full view (seed 0's are all behind parked cars or at the border but one)."""
    return list(simulate_frames(SimConfig(seed=1, frames=10, rate_hz=2.5)))


def _read_log(path: Path) -> tuple[dict[str, list[Any]], dict[str, dict[str, str]], list[int]]:
    """Every message decoded with the project's decoders, by topic; metadata; log times."""
    decoded: dict[str, list[Any]] = {}
    log_times = []
    with path.open("rb") as stream:
        reader = make_reader(stream)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema is not None
            decoder = decoder_for(
                channel.message_encoding, schema.name, schema.encoding, schema.data
            )
            assert decoder is not None, f"no decoder for {channel.topic} ({schema.name})"
            decoded.setdefault(channel.topic, []).append(
                decoder.decode(message.data, channel.topic, message.log_time)
            )
            log_times.append(message.log_time)
    return decoded, metadata, log_times


# --- determinism ------------------------------------------------------------------------------


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path: Path) -> None:
    paths = [tmp_path / f"{name}.mcap" for name in ("a", "b", "c")]
    for path, seed in zip(paths, (7, 7, 8), strict=True):
        write_simulated_log(path, SimConfig(seed=seed, frames=3, **SMALL))
    a, b, c = (p.read_bytes() for p in paths)
    assert a == b
    assert a != c


# --- the written log --------------------------------------------------------------------------


@pytest.mark.parametrize("encoding", ["foxglove", "ros2"])
def test_log_decodes_to_what_was_simulated(tmp_path: Path, encoding: str) -> None:
    config = SimConfig(seed=3, frames=3, encoding=encoding, width=320, height=180)  # type: ignore[arg-type]
    path = tmp_path / "sim.mcap"
    summary = write_simulated_log(path, config)
    decoded, metadata, log_times = _read_log(path)
    frames = list(simulate_frames(config))

    assert log_times == sorted(log_times)
    assert summary.bytes == path.stat().st_size
    assert summary.frames == len(decoded[config.camera_topic]) == config.frames
    assert summary.truth_boxes == sum(len(m.boxes) for m in decoded[config.truth_topic])
    record = metadata[METADATA_NAME]
    assert (record["seed"], record["lighting"]) == ("3", "day")
    assert json.loads(record["config"])["width"] == 320

    for frame, image, scan, truth, calib in zip(
        frames,
        decoded[config.camera_topic],
        decoded[config.lidar_topic],
        decoded[config.truth_topic],
        decoded[config.calibration_topic],
        strict=True,
    ):
        assert image.rgb.shape == frame.image.rgb.shape
        assert np.abs(image.rgb.astype(int) - frame.image.rgb).mean() < 3.0  # jpeg
        assert (image.stamp_ns, image.frame_id) == (frame.image.stamp_ns, config.camera_frame)
        np.testing.assert_array_equal(scan.points, frame.scan.points)
        assert scan.frame_id == config.lidar_frame
        np.testing.assert_allclose(truth.boxes.xyxy, frame.truth.boxes.xyxy, atol=1e-4)
        np.testing.assert_array_equal(truth.boxes.track_id, frame.truth.boxes.track_id)
        np.testing.assert_allclose(truth.boxes.visibility, frame.truth.boxes.visibility, atol=1e-6)
        assert truth.stamp_ns == image.stamp_ns
        assert calib.frame_id == image.frame_id
        np.testing.assert_allclose(calib.K, CameraModel(320, 180).intrinsics())

    (transforms,) = decoded["/tf_static"]
    by_child = {t.child_frame: t for t in transforms}
    assert set(by_child) == {config.camera_frame, config.lidar_frame}
    for expected in static_transforms(config):
        got = by_child[expected.child_frame]
        assert got.parent_frame == "base_link"
        np.testing.assert_allclose(got.matrix(), expected.matrix(), atol=1e-9)

    # the ego's odometry: odom -> base_link at each scan's stamp, where the LiDAR was
    odometry = [t for message in decoded["/tf"] for t in message]
    assert [t.stamp_ns for t in odometry] == [f.scan.stamp_ns for f in frames]
    lidar = by_child[config.lidar_frame].matrix()
    for frame, pose in zip(frames, odometry, strict=True):
        assert (pose.parent_frame, pose.child_frame, pose.static) == ("odom", "base_link", False)
        np.testing.assert_allclose(pose.matrix() @ lidar, frame.world_from_lidar, atol=1e-6)
    along = [float(t.translation[0]) for t in odometry]
    assert np.all(np.diff(along) > 0)  # the ego drives forward


def test_camera_looks_forward_in_optical_convention() -> None:
    (cam, _) = static_transforms(SimConfig())
    rot = cam.matrix()[:3, :3]
    np.testing.assert_allclose(rot @ [0, 0, 1], [1, 0, 0], atol=1e-12)  # z_cam = forward
    np.testing.assert_allclose(rot @ [1, 0, 0], [0, -1, 0], atol=1e-12)  # x_cam = right
    np.testing.assert_allclose(rot @ [0, 1, 0], [0, 0, -1], atol=1e-12)  # y_cam = down


def test_default_camera_is_kittis() -> None:
    """1242x375 with KITTI's rectified focal length (721.5 px) within a pixel, 1.65 m up."""
    calib = CameraModel().calibration("camera_front")
    assert (calib.width, calib.height) == (1242, 375)
    assert calib.K[0, 0] == pytest.approx(721.5, abs=1.0)
    assert CameraModel().base_from_camera()[2, 3] == pytest.approx(1.65)


def test_oncoming_cars_pass_and_never_run_through_a_pedestrian(
    day_frames: list[SimFrame],
) -> None:
    world = day_frames[0].world
    assert world.traffic and all(car.velocity_mps < 0 for car in world.traffic)
    dims = world.car
    seen = False
    for frame in day_frames:
        t = (frame.image.stamp_ns - START_NS) / 1e9
        for car in world.traffic:
            for ped in frame.pedestrians_camera:
                dx, dy = abs(ped.centre[0] - car.x_at(t)), abs(ped.centre[1] - car.y_m)
                assert dx > dims.length / 2 or dy > dims.width / 2, "a car drove through"
        # the camera's primitives: the static scene, then the moving cars, then pedestrians
        first = len(world.scene.primitives)
        last = first + len(world.traffic_at(t))
        shown = frame.rendered.primitive
        seen |= bool(np.any((shown >= first) & (shown < last)))
    assert seen, "some oncoming car is in view"


def test_stamps_jitter_and_log_times_trail(day_frames: list[SimFrame]) -> None:
    timing = SimConfig().timing
    skews = np.array([f.scan.stamp_ns - f.image.stamp_ns for f in day_frames]) / 1e6
    assert np.all(np.abs(skews) <= timing.lidar_offset_ms + 2 * timing.jitter_ms)
    assert np.all(skews != 0)
    assert len(set(skews.round(3))) == len(skews)
    for f in day_frames:
        assert f.image.log_time_ns > f.image.stamp_ns
        assert f.scan.log_time_ns > f.scan.stamp_ns
        assert f.truth.log_time_ns == f.image.log_time_ns


# --- truth against the renderer ----------------------------------------------------------------


def _rendered_extent(frame: SimFrame, ped_id: int) -> np.ndarray:
    ys, xs = np.nonzero(frame.rendered.object_id == ped_id)
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=float)


def test_truth_box_of_fully_visible_pedestrian_bounds_its_pixels(
    day_frames: list[SimFrame],
) -> None:
    checked = 0
    for frame in day_frames:
        h, w = frame.image.rgb.shape[:2]
        boxes = frame.truth.boxes
        for box, ped_id, vis in zip(boxes.xyxy, boxes.track_id, boxes.visibility, strict=True):
            on_border = box[0] <= 0 or box[1] <= 0 or box[2] >= w or box[3] >= h
            if vis < 1.0 or on_border:
                continue
            np.testing.assert_allclose(box, _rendered_extent(frame, ped_id), atol=BOX_TOLERANCE_PX)
            checked += 1
    assert checked >= 3


def test_every_truth_box_contains_the_visible_pixels(day_frames: list[SimFrame]) -> None:
    for frame in day_frames:
        boxes = frame.truth.boxes
        for box, ped_id in zip(boxes.xyxy, boxes.track_id, strict=True):
            extent = _rendered_extent(frame, ped_id)
            assert np.all(extent[:2] >= box[:2] - BOX_TOLERANCE_PX)
            assert np.all(extent[2:] <= box[2:] + BOX_TOLERANCE_PX)


def _render_alone(frame: SimFrame, ped: PosedPedestrian) -> RenderResult:
    """The pedestrian's parts rendered with nothing else in the world."""
    camera = CameraModel()
    return render(
        camera,
        frame.world_from_camera,
        list(ped.parts),
        lambda x, y: np.zeros((len(x), 3)),
        lighting_model("day"),
        frame.world_from_camera @ np.linalg.inv(camera.base_from_camera()),
        np.random.default_rng(0),
    )


def test_visibility_counts_the_pedestrian_rendered_alone(day_frames: list[SimFrame]) -> None:
    for frame in day_frames[::3]:
        for ped in frame.pedestrians_camera:
            alone = _render_alone(frame, ped)
            own = frame.rendered.own_pixels.get(ped.ped_id, 0)
            assert alone.visible_pixels(ped.ped_id) == own
            assert frame.rendered.visible_pixels(ped.ped_id) <= own


def test_truth_box_bounds_the_pedestrian_rendered_alone(day_frames: list[SimFrame]) -> None:
    """Occluded or not, the box is the extent of the whole body as the renderer draws it."""
    checked = 0
    for frame in day_frames[::2]:
        h, w = frame.image.rgb.shape[:2]
        for ped in frame.pedestrians_camera:
            box = pedestrian_box(ped, CameraModel(), frame.world_from_camera)
            if box is None or box[0] <= 0 or box[1] <= 0 or box[2] >= w or box[3] >= h:
                continue
            alone = _render_alone(frame, ped)
            ys, xs = np.nonzero(alone.object_id == ped.ped_id)
            extent = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=float)
            np.testing.assert_allclose(box, extent, atol=BOX_TOLERANCE_PX)
            checked += 1
    assert checked >= 8


def test_pedestrian_behind_parked_car_is_partly_hidden(day_frames: list[SimFrame]) -> None:
    world = day_frames[0].world
    (hidden,) = [t.plan for t in world.tracks if t.plan.behaviour == Behaviour.CROSS_BEHIND_CAR]
    # the last frame before it steps out from behind the car placed on the line of sight
    frame = [f for f in day_frames if (f.image.stamp_ns - START_NS) / 1e9 < hidden.start_s][-1]
    boxes = frame.truth.boxes
    own = frame.rendered.own_pixels[hidden.ped_id]
    visible = frame.rendered.visible_pixels(hidden.ped_id)
    assert own > 0 and visible < own
    if hidden.ped_id in boxes.track_id:
        assert boxes.visibility[list(boxes.track_id).index(hidden.ped_id)] < 1.0
    # what hides it: parked-car pixels nearer than the pedestrian inside its unoccluded extent
    x0, y0, x1, y1 = _own_extent(frame, hidden.ped_id)
    region = frame.rendered.primitive[y0:y1, x0:x1]
    materials = {frame.camera_primitives[i].material for i in np.unique(region) if i >= 0}
    assert materials & CAR_MATERIALS


def _own_extent(frame: SimFrame, ped_id: int) -> tuple[int, int, int, int]:
    (ped,) = [p for p in frame.pedestrians_camera if p.ped_id == ped_id]
    box = pedestrian_box(ped, CameraModel(), frame.world_from_camera)
    assert box is not None
    x0, y0, x1, y1 = box
    return int(x0), int(y0), int(np.ceil(x1)), int(np.ceil(y1))


def test_pedestrians_occlude_one_another_somewhere(day_frames: list[SimFrame]) -> None:
    """Some pedestrian pixel that is hidden is hidden by another pedestrian."""
    found = False
    for frame in day_frames:
        for ped in frame.pedestrians_camera:
            own = frame.rendered.own_pixels.get(ped.ped_id, 0)
            if own == 0 or frame.rendered.visible_pixels(ped.ped_id) == own:
                continue
            x0, y0, x1, y1 = _own_extent(frame, ped.ped_id)
            ids = set(np.unique(frame.rendered.object_id[y0:y1, x0:x1])) - {0, ped.ped_id}
            found |= bool(ids)
    assert found


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), lighting=st.sampled_from(["day", "dusk", "night"]))
def test_truth_boxes_are_valid(seed: int, lighting: str) -> None:
    config = SimConfig(seed=seed, frames=2, rate_hz=0.5, lighting=lighting, **SMALL)  # type: ignore[arg-type]
    for frame in simulate_frames(config):
        b = frame.truth.boxes
        assert np.all(b.xyxy[:, :2] >= 0) and np.all(b.xyxy[:, 2] <= config.width)
        assert np.all(b.xyxy[:, 3] <= config.height)
        assert np.all(b.xyxy[:, 2:] > b.xyxy[:, :2])
        assert np.all((b.visibility >= config.min_truth_visibility) & (b.visibility <= 1.0))
        assert np.all((b.track_id >= 1) & (b.track_id <= config.pedestrians))
        assert len(set(b.track_id)) == len(b)
        assert np.all(b.range_m > 0)
        assert frame.truth.frame_id == frame.image.frame_id


# --- LiDAR against the geometry -----------------------------------------------------------------


def _world_points(frame: SimFrame) -> np.ndarray:
    m = frame.world_from_lidar
    return frame.returns.points.astype(np.float64) @ m[:3, :3].T + m[:3, 3]


def test_lidar_points_on_pedestrians_lie_on_their_bodies(day_frames: list[SimFrame]) -> None:
    config = SimConfig()
    margin = 4 * config.lidar_range_noise_m + LIDAR_QUANTUM_M
    checked = 0
    for frame in day_frames:
        world = _world_points(frame)
        for ped in frame.pedestrians_lidar:
            pts = world[frame.returns.object_id == ped.ped_id]
            for p in pts:
                inside = [
                    np.linalg.norm((p - part.center) @ part.rotation / (part.half_size + margin))
                    for part in ped.parts
                ]
                assert min(inside) <= 1.0
            checked += len(pts)
    assert checked > 50


LIDAR_QUANTUM_M = 1.0 / 128.0


def test_lidar_range_of_pedestrian_matches_truth_range(day_frames: list[SimFrame]) -> None:
    body_depth_m = 0.3  # the surface facing the sensor is this much nearer than the torso centre
    compared = 0
    for frame in day_frames:
        world = _world_points(frame)
        camera_origin = frame.world_from_camera[:3, 3]
        b = frame.truth.boxes
        for ped_id, range_m in zip(b.track_id, b.range_m, strict=True):
            pts = world[frame.returns.object_id == ped_id]
            if len(pts) < 5:
                continue
            median = float(np.median(np.linalg.norm(pts - camera_origin, axis=1)))
            assert range_m - body_depth_m <= median <= range_m + 0.05
            compared += 1
    assert compared >= 5


def test_lidar_noise_and_dropout_follow_the_config() -> None:
    def scan(**kw: float) -> SimFrame:
        return next(iter(simulate_frames(SimConfig(seed=5, frames=1, **SMALL, **kw))))  # type: ignore[arg-type]

    exact = scan(lidar_range_noise_m=0.0, lidar_dropout=0.0)
    noisy = scan(lidar_range_noise_m=0.05, lidar_dropout=0.0)
    sparse = scan(lidar_range_noise_m=0.0, lidar_dropout=0.3)
    ground = exact.returns.primitive == GROUND_HIT
    assert np.all(np.abs(_world_points(exact)[ground, 2]) <= LIDAR_QUANTUM_M)
    ranges = [np.linalg.norm(f.returns.points, axis=1) for f in (exact, noisy)]
    assert 0.04 < float(np.std(ranges[1] - ranges[0])) < 0.06
    kept = len(sparse.returns.points) / len(exact.returns.points)
    assert 0.67 < kept < 0.73
    r = np.linalg.norm(noisy.returns.points, axis=1)
    assert r.min() >= 0.5 - 0.25 and r.max() <= 80.0 + 0.25


# --- lighting ---------------------------------------------------------------------------------


def test_night_is_darker_than_dusk_is_darker_than_day() -> None:
    means = {}
    for lighting in ("day", "dusk", "night"):
        (frame,) = simulate_frames(
            SimConfig(seed=2, frames=1, lighting=lighting, width=320, height=180)
        )  # type: ignore[arg-type]
        means[lighting] = float(frame.image.rgb.mean())
    assert means["night"] < 0.5 * means["dusk"] < 0.5 * means["day"]


def test_night_headlights_light_the_near_road_not_the_far() -> None:
    (frame,) = simulate_frames(SimConfig(seed=2, frames=1, lighting="night", width=320, height=180))
    road = frame.rendered.primitive == GROUND_INDEX
    grey = frame.image.rgb.mean(axis=2)
    near = grey[road & (frame.rendered.depth < 12.0)].mean()
    far = grey[road & (frame.rendered.depth > 40.0)].mean()
    assert near > 3.0 * far


# --- geometry and people (properties) ----------------------------------------------------------


unit = st.floats(-1.0, 1.0)
positive = st.floats(0.1, 2.0)


@settings(max_examples=60, deadline=None)
@given(
    shape=st.sampled_from(list(Shape)),
    half=st.tuples(positive, positive, positive),
    yaw=st.floats(-3.2, 3.2),
    direction=st.tuples(unit, unit, unit),
)
def test_ray_hits_lie_on_the_surface(
    shape: Shape, half: tuple[float, float, float], yaw: float, direction: tuple[float, ...]
) -> None:
    if shape == Shape.CYLINDER:
        half = (half[0], half[0], half[2])
    prim = make_primitive(shape, np.array([5.0, 1.0, 0.5]), np.array(half), Material.PLAIN,
                          np.ones(3), rotation=rotation_z(yaw))  # fmt: skip
    origin = np.zeros(3)
    d = np.array(direction) / max(float(np.linalg.norm(direction)), 1.0)
    aim = prim.center + prim.rotation @ (d * prim.half_size * 0.9)  # a point inside it
    t = intersect(prim, origin, aim[None, :])[0]
    assert np.isfinite(t)
    p = prim.to_local(origin + t * aim)
    q = np.abs(p) / prim.half_size
    if shape == Shape.BOX:
        assert abs(q.max() - 1.0) < 1e-9
    elif shape == Shape.ELLIPSOID:
        assert abs(np.linalg.norm(p / prim.half_size) - 1.0) < 1e-9
    else:
        assert abs(max(np.hypot(p[0], p[1]) / half[0], q[2]) - 1.0) < 1e-9
    before = prim.to_local(origin + 0.999 * t * aim)
    assert intersect(prim, origin + 0.999 * t * aim, aim[None, :])[0] < np.inf
    assert not _inside(shape, before, prim.half_size)


def _inside(shape: Shape, p: np.ndarray, half: np.ndarray) -> bool:
    if shape == Shape.BOX:
        return bool(np.all(np.abs(p) < half))
    if shape == Shape.ELLIPSOID:
        return bool(np.linalg.norm(p / half) < 1.0)
    return bool(np.hypot(p[0], p[1]) < half[0] and abs(p[2]) < half[2])


@settings(max_examples=40, deadline=None)
@given(
    centre=st.tuples(st.floats(-3, 3), st.floats(-2, 2), st.floats(3, 40)),
    semi=st.tuples(st.floats(0.05, 0.8), st.floats(0.05, 0.8), st.floats(0.05, 0.8)),
    yaw=st.floats(-3.2, 3.2),
)
def test_ellipsoid_extent_bounds_its_projected_surface(
    centre: tuple[float, float, float], semi: tuple[float, float, float], yaw: float
) -> None:
    camera = CameraModel()
    prim = make_primitive(Shape.ELLIPSOID, np.array(centre), np.array(semi), Material.PLAIN,
                          np.ones(3), rotation=rotation_z(yaw))  # fmt: skip
    extent = ellipsoid_extent(prim, camera, np.eye(4))  # the camera at the world origin
    assert extent is not None
    u0, u1, v0, v1 = extent
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(20000, 3))
    surface = (dirs / np.linalg.norm(dirs, axis=1, keepdims=True)) * semi @ prim.rotation.T
    surface += prim.center
    K = camera.intrinsics()
    uv = surface @ K.T
    u, v = uv[:, 0] / uv[:, 2], uv[:, 1] / uv[:, 2]
    size = max(u1 - u0, v1 - v0)
    assert u.min() >= u0 - 1e-6 and u.max() <= u1 + 1e-6
    assert v.min() >= v0 - 1e-6 and v.max() <= v1 + 1e-6
    assert u.min() - u0 < 0.05 * size and u1 - u.max() < 0.05 * size
    assert v.min() - v0 < 0.05 * size and v1 - v.max() < 0.05 * size


@settings(max_examples=40, deadline=None)
@given(phase=st.floats(0.0, 2 * np.pi), speed=st.floats(0.0, 1.6), seed=st.integers(0, 1000))
def test_a_walking_pedestrian_keeps_a_foot_on_the_ground(
    phase: float, speed: float, seed: int
) -> None:
    appearance = random_appearance(np.random.default_rng(seed), (1.5, 1.95))
    plan = PedestrianPlan(1, Behaviour.SIDEWALK, appearance, np.zeros((2, 2)), 1.4, 0.0)
    ped = pose_pedestrian(plan, np.zeros(2), 0.3, speed, phase, BodyDims(), GaitConfig())
    low = [p.center[2] - np.sqrt(_vertical_extent(p)) for p in ped.parts]
    high = [p.center[2] + np.sqrt(_vertical_extent(p)) for p in ped.parts]
    assert -0.005 <= min(low) <= 0.01
    assert abs(max(high) - appearance.height_m) < 0.06 * appearance.height_m
    assert len(ped.parts) == 17


def test_walking_swings_the_legs() -> None:
    appearance = random_appearance(np.random.default_rng(0), (1.75, 1.75))
    plan = PedestrianPlan(1, Behaviour.SIDEWALK, appearance, np.zeros((2, 2)), 1.4, 0.0)

    def feet(phase: float, speed: float) -> np.ndarray:
        ped = pose_pedestrian(plan, np.zeros(2), 0.0, speed, phase, BodyDims(), GaitConfig())
        return np.array([p.center[0] for p in ped.parts if p.material == Material.SHOE])

    standing = feet(np.pi / 2, 0.0)
    stride = feet(np.pi / 2, 1.4)
    assert np.ptp(standing) < 0.01  # feet side by side
    assert np.ptp(stride) > 0.4  # one forward, one back
    np.testing.assert_allclose(feet(3 * np.pi / 2, 1.4), stride[::-1], atol=1e-9)


def _vertical_extent(p: Any) -> float:
    return float(((p.rotation * p.half_size**2) @ p.rotation.T)[2, 2])


@settings(max_examples=50, deadline=None)
@given(q=st.tuples(unit, unit, unit, unit).filter(lambda q: np.linalg.norm(q) > 0.1))
def test_quaternion_round_trip(q: tuple[float, float, float, float]) -> None:
    quat = np.array(q) / np.linalg.norm(q)
    rot = Transform("a", "b", 0, np.zeros(3), quat).matrix()[:3, :3]
    back = Transform("a", "b", 0, np.zeros(3), quaternion_xyzw(rot)).matrix()[:3, :3]
    np.testing.assert_allclose(back, rot, atol=1e-9)


# --- configuration ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"frames": 0}, "frames"),
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"lighting": "noon"}, "lighting"),
        ({"encoding": "ros1"}, "encoding"),
        ({"image_format": "gif"}, "format"),
        ({"width": 8}, "width"),
        ({"pedestrians": -1}, "pedestrians"),
        ({"hfov_deg": 170.0}, "hfov_deg"),
        ({"jpeg_quality": 0}, "jpeg_quality"),
        ({"lidar_dropout": 1.0}, "lidar_dropout"),
    ],
)
def test_bad_config_is_a_usage_error(change: dict[str, Any], message: str) -> None:
    with pytest.raises(UsageError, match=message):
        dataclasses.replace(SimConfig(), **change)


def test_no_pedestrians_no_truth() -> None:
    frames = list(simulate_frames(SimConfig(frames=2, pedestrians=0, **SMALL)))
    assert all(len(f.truth.boxes) == 0 for f in frames)
    assert all(np.all(f.returns.object_id == 0) for f in frames)
