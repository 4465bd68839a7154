"""The whole simulated world: the static street plus pedestrians planned to make the log useful.

Pedestrian behaviours, in the order they are handed out (then plain sidewalk walkers):
a sidewalk walker; a pedestrian waiting behind a parked car on the ego's side who steps out
into the gap behind it as the ego approaches, waits at the lane edge and crosses once the ego
has passed; a pair walking side by side on one sidewalk, lined up so
that the one nearer the road hides part of the other; a pedestrian crossing at the zebra
crossing ahead; and one standing on the sidewalk. Each is placed relative to where the ego is at
a random moment of the log, so that the camera sees it for much of the log.

Cars drive towards the ego in the other lane (`TrafficConfig`), passing in front of the
pedestrians on the far side; a car whose path would run through a pedestrian (one crossing the
street) is left out rather than driven through them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mcaptools.sim.geometry import Primitive
from mcaptools.sim.pedestrian import (
    Behaviour,
    BodyDims,
    GaitConfig,
    PedestrianPlan,
    PedestrianTrack,
    PosedPedestrian,
    pose_pedestrian,
    random_appearance,
    simulate_track,
)
from mcaptools.sim.scene import (
    CAR_COLORS,
    CarDims,
    StaticScene,
    StreetLayout,
    build_buildings,
    build_poles,
    car_primitives,
    carve_gaps,
    ego_position,
    plan_parked_cars,
)
from mcaptools.types import FloatArray


@dataclass(frozen=True)
class CrowdConfig:
    """How pedestrians are placed (metres ahead of the ego's camera, seconds, m/s): walkers
    start 8-40 m ahead and the crossings lie 10-40 m ahead, so that over a log the camera sees
    pedestrians from about 5 m (the nearest a sidewalk stays in view) to 40 m, as drive logs do."""

    ahead_m: tuple[float, float] = (8.0, 40.0)
    anchor_fraction: float = 0.4
    walk_speed_mps: tuple[float, float] = (1.0, 1.6)
    adult_height_m: tuple[float, float] = (1.55, 1.92)
    hidden_ahead_m: tuple[float, float] = (10.0, 30.0)
    hidden_start_y_m: float = 5.7
    cross_start_fraction: tuple[float, float] = (0.15, 0.5)
    crosswalk_ahead_m: tuple[float, float] = (10.0, 40.0)
    crosswalk_jitter_m: float = 1.0
    crosswalk_start_fraction: tuple[float, float] = (0.0, 0.3)
    pair_lanes_m: tuple[float, float] = (6.1, 7.5)
    pair_bearing_jitter_m: float = 0.4
    standing_y_m: float = 7.7
    camera_forward_m: float = 1.6
    route_length_m: float = 300.0


@dataclass(frozen=True)
class TrafficConfig:
    """Oncoming cars: their lane (y, metres; the ego drives at -y), speeds (m/s; 25-43 km/h, a
    city street), gaps between one and the next (metres), and the least distance (metres)
    between a car's footprint and a pedestrian below which the car is left out."""

    lane_y_m: float = 1.5
    speed_mps: tuple[float, float] = (7.0, 12.0)
    gap_m: tuple[float, float] = (15.0, 70.0)
    first_ahead_m: tuple[float, float] = (10.0, 60.0)
    pedestrian_clearance_m: float = 1.0


@dataclass(frozen=True)
class MovingCar:
    """A car at (`x0_m` + `velocity_mps` t, `y_m`) at time t (seconds), facing where it drives."""

    x0_m: float
    y_m: float
    velocity_mps: float
    color: FloatArray

    def x_at(self, t_s: float) -> float:
        return self.x0_m + self.velocity_mps * t_s


#: Pedestrian tracks run this much longer than the log (seconds), for stamps that jitter past it.
TRACK_MARGIN_S = 1.0
#: Least gap between a hiding car and its neighbours (metres).
PARKING_GAP_M = 0.6

BEHAVIOUR_ORDER = (
    Behaviour.SIDEWALK,
    Behaviour.CROSS_BEHIND_CAR,
    Behaviour.PAIR,
    Behaviour.PAIR,
    Behaviour.CROSSWALK,
    Behaviour.STANDING,
)


@dataclass(frozen=True)
class World:
    """Static scenery and the pedestrians' tracks; `at(t)` gives what exists at time t."""

    layout: StreetLayout
    scene: StaticScene
    tracks: tuple[PedestrianTrack, ...]
    body: BodyDims
    gait: GaitConfig
    traffic: tuple[MovingCar, ...] = ()
    car: CarDims = field(default_factory=CarDims)

    def traffic_at(self, t_s: float) -> list[Primitive]:
        """The parts of every moving car at time `t_s`."""
        prims: list[Primitive] = []
        for car in self.traffic:
            facing = float(np.sign(car.velocity_mps)) or 1.0
            prims.extend(car_primitives(car.x_at(t_s), car.y_m, car.color, self.car, facing))
        return prims

    def pedestrians_at(self, t_s: float) -> list[PosedPedestrian]:
        """Every pedestrian posed at time `t_s`."""
        posed = []
        for track in self.tracks:
            xy, heading, speed, phase = track.state(t_s)
            posed.append(
                pose_pedestrian(track.plan, xy, heading, speed, phase, self.body, self.gait)
            )
        return posed

    def primitives_at(self, t_s: float) -> list[Primitive]:
        """Static primitives, the moving cars' and every pedestrian's parts at time `t_s`."""
        prims = list(self.scene.primitives) + self.traffic_at(t_s)
        for ped in self.pedestrians_at(t_s):
            prims.extend(ped.parts)
        return prims


def build_world(
    rng: np.random.Generator,
    pedestrians: int,
    duration_s: float,
    layout: StreetLayout | None = None,
    crowd: CrowdConfig | None = None,
    traffic: TrafficConfig | None = None,
) -> World:
    """A random street with `pedestrians` pedestrians for a log of `duration_s` seconds."""
    layout = layout or StreetLayout()
    crowd = crowd or CrowdConfig()
    traffic = traffic or TrafficConfig()
    dims = CarDims()
    gait = GaitConfig()
    street_end = float(ego_position(duration_s, layout)[0]) + layout.view_ahead_m
    buildings = build_buildings(rng, layout, street_end)
    cars = plan_parked_cars(rng, layout, dims, street_end)
    crosswalk_x = _camera_x(rng.uniform(0.0, crowd.anchor_fraction * duration_s), layout, crowd)
    crosswalk_x += rng.uniform(*crowd.crosswalk_ahead_m)
    planner = _Planner(rng, layout, crowd, duration_s, cars, crosswalk_x)
    plans = planner.plan(pedestrians)
    crosswalk_gap = layout.crosswalk_half_width_m + layout.crosswalk_clearance_m
    crossings = [(crosswalk_x, crosswalk_gap), *planner.crossings]
    kept = carve_gaps(cars, crossings, dims)
    kept = [c for c in kept if not _overlaps_hider(c, planner.hiders, dims)] + planner.hiders
    prims = list(buildings)
    for car in kept:
        color = CAR_COLORS[rng.integers(len(CAR_COLORS))]
        prims.extend(car_primitives(float(car[0]), float(car[1]), color, dims))
    prims.extend(build_poles(rng, layout, [x for x, _ in crossings], street_end))
    scene = StaticScene(tuple(prims), crosswalk_x, tuple(kept))
    tracks = tuple(simulate_track(p, duration_s + TRACK_MARGIN_S, layout, gait) for p in plans)
    moving = plan_traffic(rng, traffic, layout, duration_s, street_end)
    clearance = traffic.pedestrian_clearance_m
    moving = [c for c in moving if not _runs_through(c, tracks, dims, clearance)]
    return World(layout, scene, tracks, BodyDims(), gait, tuple(moving), dims)


def plan_traffic(
    rng: np.random.Generator,
    traffic: TrafficConfig,
    layout: StreetLayout,
    duration_s: float,
    street_end_m: float,
) -> list[MovingCar]:
    """Oncoming cars spaced along the other lane at t = 0, far enough to keep coming all log."""
    cars = []
    x = float(ego_position(0.0, layout)[0]) + rng.uniform(*traffic.first_ahead_m)
    end = street_end_m + traffic.speed_mps[1] * duration_s
    while x < end:
        color = CAR_COLORS[rng.integers(len(CAR_COLORS))]
        speed = float(rng.uniform(*traffic.speed_mps))
        cars.append(MovingCar(x, traffic.lane_y_m, -speed, color))
        x += float(rng.uniform(*traffic.gap_m))
    return cars


def _runs_through(
    car: MovingCar, tracks: tuple[PedestrianTrack, ...], dims: CarDims, clearance_m: float
) -> bool:
    """Whether the car's footprint comes within `clearance_m` of a pedestrian at any sample."""
    for track in tracks:
        t = np.arange(len(track.xy)) * track.step_s
        dx = np.abs(track.xy[:, 0] - (car.x0_m + car.velocity_mps * t))
        dy = np.abs(track.xy[:, 1] - car.y_m)
        near = (dx < dims.length / 2.0 + clearance_m) & (dy < dims.width / 2.0 + clearance_m)
        if bool(np.any(near)):
            return True
    return False


def _overlaps_hider(car: FloatArray, hiders: list[FloatArray], dims: CarDims) -> bool:
    """Whether a planned parked car stands where a hiding car is placed (same side)."""
    return any(
        np.sign(car[1]) == np.sign(h[1]) and abs(car[0] - h[0]) < dims.length + PARKING_GAP_M
        for h in hiders
    )


def _camera_x(t_s: float, layout: StreetLayout, crowd: CrowdConfig) -> float:
    return float(ego_position(t_s, layout)[0] + crowd.camera_forward_m)


class _Planner:
    """Hands out behaviours and routes; records crossings (gaps to carve) and hiding cars."""

    def __init__(
        self,
        rng: np.random.Generator,
        layout: StreetLayout,
        crowd: CrowdConfig,
        duration_s: float,
        cars: list[FloatArray],
        crosswalk_x: float,
    ) -> None:
        self.rng = rng
        self.layout = layout
        self.crowd = crowd
        self.duration_s = duration_s
        self.cars = cars
        self.crosswalk_x = crosswalk_x
        self.crossings: list[tuple[float, float]] = []
        self.hiders: list[FloatArray] = []

    def plan(self, count: int) -> list[PedestrianPlan]:
        plans: list[PedestrianPlan] = []
        while len(plans) < count:
            i = len(plans)
            behaviour = BEHAVIOUR_ORDER[i] if i < len(BEHAVIOUR_ORDER) else Behaviour.SIDEWALK
            if behaviour == Behaviour.PAIR and count - i >= 2:
                plans.extend(self._pair(i + 1))
                continue
            if behaviour == Behaviour.PAIR:
                behaviour = Behaviour.SIDEWALK
            plans.append(self._single(i + 1, behaviour))
        return plans

    def _anchor(self) -> tuple[float, float]:
        """A random moment of the log and the camera's x then."""
        t = float(self.rng.uniform(0.0, self.crowd.anchor_fraction * self.duration_s))
        return t, _camera_x(t, self.layout, self.crowd)

    def _speed(self) -> float:
        return float(self.rng.uniform(*self.crowd.walk_speed_mps))

    def _plan(
        self,
        ped_id: int,
        behaviour: Behaviour,
        route: list[tuple[float, float]],
        speed: float,
        start_s: float,
    ) -> PedestrianPlan:
        return PedestrianPlan(
            ped_id=ped_id,
            behaviour=behaviour,
            appearance=random_appearance(self.rng, self.crowd.adult_height_m),
            waypoints=np.array(route, dtype=np.float64),
            speed_mps=speed,
            start_s=start_s,
        )

    def _single(self, ped_id: int, behaviour: Behaviour) -> PedestrianPlan:
        if behaviour == Behaviour.CROSS_BEHIND_CAR:
            return self._hidden_crossing(ped_id)
        if behaviour == Behaviour.CROSSWALK:
            return self._crosswalk(ped_id)
        if behaviour == Behaviour.STANDING:
            return self._standing(ped_id)
        return self._sidewalk(ped_id)

    def _sidewalk(self, ped_id: int) -> PedestrianPlan:
        t, cam_x = self._anchor()
        side = float(self.rng.choice([-1.0, 1.0]))
        direction = float(self.rng.choice([-1.0, 1.0]))
        speed = self._speed()
        y = side * float(self.rng.uniform(*self.layout.walk_lane_m))
        x0 = cam_x + float(self.rng.uniform(*self.crowd.ahead_m)) - direction * speed * t
        route = [(x0, y), (x0 + direction * self.crowd.route_length_m, y)]
        return self._plan(ped_id, Behaviour.SIDEWALK, route, speed, 0.0)

    def _pair(self, first_id: int) -> list[PedestrianPlan]:
        """Two walkers side by side whose bearings from the camera overlap at the anchor time."""
        t, cam_x = self._anchor()
        side = float(self.rng.choice([-1.0, 1.0]))
        direction = float(self.rng.choice([-1.0, 1.0]))
        speed = self._speed()
        near_y, far_y = (side * y for y in self.crowd.pair_lanes_m)
        ahead = float(self.rng.uniform(*self.crowd.ahead_m))
        ratio = abs(far_y - self.layout.ego_y_m) / abs(near_y - self.layout.ego_y_m)
        jitter = float(self.rng.uniform(-1.0, 1.0)) * self.crowd.pair_bearing_jitter_m
        plans = []
        for ped_id, y, dist in ((first_id, near_y, ahead), (first_id + 1, far_y, ahead * ratio)):
            x0 = cam_x + dist + (jitter if y == far_y else 0.0) - direction * speed * t
            route = [(x0, y), (x0 + direction * self.crowd.route_length_m, y)]
            plans.append(self._plan(ped_id, Behaviour.PAIR, route, speed, 0.0))
        return plans

    def _hidden_crossing(self, ped_id: int) -> PedestrianPlan:
        """Waits behind a parked car on the ego's side, steps out into the gap behind it when
        the ego approaches, waits at the lane edge until the ego has passed, then crosses."""
        start = self.duration_s * float(self.rng.uniform(*self.crowd.cross_start_fraction))
        cam_x = _camera_x(start, self.layout, self.crowd)
        ego_side = float(np.sign(self.layout.ego_y_m)) or -1.0
        start_y = ego_side * self.crowd.hidden_start_y_m
        x = cam_x + float(self.rng.uniform(*self.crowd.hidden_ahead_m))
        # the parked car on the line of sight from the camera (at `start`) to the pedestrian
        car_y = ego_side * self.layout.parked_car_y_m
        ratio = abs(car_y - self.layout.ego_y_m) / abs(start_y - self.layout.ego_y_m)
        self.hiders.append(np.array([cam_x + (x - cam_x) * ratio, car_y]))
        self.crossings.append((x, self.layout.crossing_gap_half_m))
        far_y = -start_y
        turn = float(self.rng.choice([-1.0, 1.0]))
        route = [(x, start_y), (x, far_y), (x + turn * self.crowd.route_length_m, far_y)]
        return self._plan(ped_id, Behaviour.CROSS_BEHIND_CAR, route, self._speed(), start)

    def _crosswalk(self, ped_id: int) -> PedestrianPlan:
        side = float(self.rng.choice([-1.0, 1.0]))
        y0 = side * self.layout.walk_lane_m[0]
        jitter = self.crowd.crosswalk_jitter_m
        x = self.crosswalk_x + float(self.rng.uniform(-jitter, jitter))
        turn = float(self.rng.choice([-1.0, 1.0]))
        route = [(x, y0), (x, -y0), (x + turn * self.crowd.route_length_m, -y0)]
        start = float(self.rng.uniform(*self.crowd.crosswalk_start_fraction)) * self.duration_s
        return self._plan(ped_id, Behaviour.CROSSWALK, route, self._speed(), start)

    def _standing(self, ped_id: int) -> PedestrianPlan:
        """Stands on the sidewalk facing the street for the whole log."""
        _, cam_x = self._anchor()
        side = float(self.rng.choice([-1.0, 1.0]))
        x = cam_x + float(self.rng.uniform(*self.crowd.ahead_m))
        y = side * self.crowd.standing_y_m
        route = [(x, y), (x, y - side)]
        return self._plan(ped_id, Behaviour.STANDING, route, self._speed(), float("inf"))
