"""The simulated street: static layout, the ego vehicle's motion, pedestrians and their gait.

World frame: x along the street (the ego drives towards +x), y to the left, z up, metres;
the ground is the plane z = 0. The street, from its centre line outwards on each side: two
lanes (|y| < `lane_edge_m`), a parking strip with parked cars, the curb, the sidewalk and the
building line. The ego drives in the right-hand lane at constant speed.

Pedestrian people live in `pedestrian.py`; `world.py` puts both together.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mcaptools.sim.geometry import (
    Material,
    Primitive,
    Shape,
    make_primitive,
    rotation_x,
    rotation_z,
)
from mcaptools.types import FloatArray


@dataclass(frozen=True)
class StreetLayout:
    """Dimensions of the street (metres), its furniture and the ego's drive."""

    lane_edge_m: float = 3.0
    curb_m: float = 5.0
    sidewalk_outer_m: float = 8.5
    building_depth_m: tuple[float, float] = (8.0, 14.0)
    building_length_m: tuple[float, float] = (8.0, 22.0)
    building_height_m: tuple[float, float] = (6.0, 20.0)
    building_gap_m: tuple[float, float] = (0.0, 5.0)
    parked_car_y_m: float = 4.0
    parked_car_gap_m: tuple[float, float] = (0.8, 4.0)
    parked_car_probability: float = 0.8
    pole_y_m: float = 5.45
    pole_spacing_m: tuple[float, float] = (16.0, 26.0)
    pole_height_m: float = 5.0
    pole_radius_m: float = 0.08
    lamp_arm_m: float = 0.6
    lamp_half_width_m: float = 0.14
    lamp_half_height_m: float = 0.06
    crosswalk_half_width_m: float = 2.0
    crossing_gap_half_m: float = 1.6
    crosswalk_clearance_m: float = 0.5
    ego_y_m: float = -1.5
    ego_speed_mps: float = 6.0
    ego_length_m: float = 4.6
    ego_half_width_m: float = 0.95
    ego_front_m: float = 3.8
    view_ahead_m: float = 150.0
    behind_m: float = 40.0
    walk_lane_m: tuple[float, float] = (5.9, 7.9)


@dataclass(frozen=True)
class CarDims:
    """A parked car: a body box, a cabin box and four cylinder wheels (metres)."""

    length: float = 4.4
    width: float = 1.8
    body_bottom: float = 0.3
    body_top: float = 1.05
    cabin_length: float = 2.3
    cabin_width: float = 1.5
    cabin_top: float = 1.48
    cabin_offset: float = -0.2
    wheel_radius: float = 0.33
    wheel_half_width: float = 0.11
    wheelbase_half: float = 1.35
    wheel_out_m: float = 0.02


CAR_COLORS = np.array(
    [
        [0.75, 0.08, 0.08],
        [0.1, 0.2, 0.55],
        [0.85, 0.85, 0.85],
        [0.12, 0.12, 0.13],
        [0.55, 0.56, 0.58],
        [0.15, 0.4, 0.2],
        [0.85, 0.65, 0.1],
        [0.35, 0.2, 0.12],
    ]
)
FACADE_COLORS = np.array(
    [
        [0.7, 0.62, 0.5],
        [0.55, 0.3, 0.24],
        [0.78, 0.76, 0.7],
        [0.45, 0.47, 0.5],
        [0.8, 0.7, 0.45],
        [0.6, 0.5, 0.45],
        [0.36, 0.4, 0.36],
    ]
)
GLASS_COLOR = np.array([0.18, 0.24, 0.32])
POLE_COLOR = np.array([0.32, 0.34, 0.33])
TIRE_COLOR = np.array([0.06, 0.06, 0.06])
LAMP_COLOR = np.array([0.9, 0.88, 0.75])
# --- static scenery --------------------------------------------------------------------------


@dataclass(frozen=True)
class StaticScene:
    """Everything that does not move: primitives plus where the crosswalk is (for the ground)."""

    primitives: tuple[Primitive, ...]
    crosswalk_x_m: float
    parked_cars: tuple[FloatArray, ...]


def _box(
    center: tuple[float, float, float],
    half: tuple[float, float, float],
    material: Material,
    color: FloatArray,
    seed: int = 0,
    secondary: FloatArray | None = None,
    rotation: FloatArray | None = None,
) -> Primitive:
    return make_primitive(
        Shape.BOX,
        np.array(center),
        np.array(half),
        material,
        color,
        rotation=rotation,
        secondary=secondary,
        seed=seed,
    )


def build_buildings(
    rng: np.random.Generator, layout: StreetLayout, street_end_m: float
) -> list[Primitive]:
    """A row of box buildings with window facades on each side of the street."""
    prims: list[Primitive] = []
    for side in (-1.0, 1.0):
        x = -layout.behind_m
        while x < street_end_m:
            length = rng.uniform(*layout.building_length_m)
            depth = rng.uniform(*layout.building_depth_m)
            height = rng.uniform(*layout.building_height_m)
            color = FACADE_COLORS[rng.integers(len(FACADE_COLORS))] * rng.uniform(0.85, 1.1)
            y_center = side * (layout.sidewalk_outer_m + depth / 2.0)
            prims.append(
                _box(
                    (x + length / 2.0, y_center, height / 2.0),
                    (length / 2.0, depth / 2.0, height / 2.0),
                    Material.BUILDING,
                    np.clip(color, 0.0, 1.0),
                    seed=int(rng.integers(1 << 30)),
                    secondary=GLASS_COLOR,
                )
            )
            x += length + rng.uniform(*layout.building_gap_m)
    return prims


def car_primitives(
    x: float, y: float, color: FloatArray, dims: CarDims, facing: float = 1.0
) -> list[Primitive]:
    """Body, cabin and wheels of a car centred at (x, y), facing +x (`facing` 1) or -x (-1)."""
    body_h = (dims.body_top - dims.body_bottom) / 2.0
    cabin_h = (dims.cabin_top - dims.body_top) / 2.0
    # turned about z when facing -x, so the head lamps (local +x) lead
    turn = None if facing > 0 else rotation_z(np.pi)
    prims = [
        _box(
            (x, y, dims.body_bottom + body_h),
            (dims.length / 2.0, dims.width / 2.0, body_h),
            Material.CAR_BODY,
            color,
            rotation=turn,
        ),
        _box(
            (x + facing * dims.cabin_offset, y, dims.body_top + cabin_h),
            (dims.cabin_length / 2.0, dims.cabin_width / 2.0, cabin_h),
            Material.CAR_CABIN,
            color,
            secondary=GLASS_COLOR,
            rotation=turn,
        ),
    ]
    wheel_axis = rotation_x(np.pi / 2.0)  # local z (the cylinder's axis) -> world y
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            prims.append(
                make_primitive(
                    Shape.CYLINDER,
                    np.array(
                        [
                            x + sx * dims.wheelbase_half,
                            y + sy * (dims.width / 2.0 - dims.wheel_half_width + dims.wheel_out_m),
                            dims.wheel_radius,
                        ]
                    ),
                    np.array([dims.wheel_radius, dims.wheel_radius, dims.wheel_half_width]),
                    Material.TIRE,
                    TIRE_COLOR,
                    rotation=wheel_axis,
                )
            )
    return prims


def plan_parked_cars(
    rng: np.random.Generator, layout: StreetLayout, dims: CarDims, street_end_m: float
) -> list[FloatArray]:
    """Centres (x, y) of parked cars along both parking strips."""
    cars: list[FloatArray] = []
    for side in (-1.0, 1.0):
        x = -layout.behind_m
        while x < street_end_m:
            if rng.uniform() < layout.parked_car_probability:
                cars.append(np.array([x + dims.length / 2.0, side * layout.parked_car_y_m]))
                x += dims.length
            else:
                x += dims.length * rng.uniform(0.5, 1.5)
            x += rng.uniform(*layout.parked_car_gap_m)
    return cars


def build_poles(
    rng: np.random.Generator, layout: StreetLayout, keep_clear: list[float], street_end_m: float
) -> list[Primitive]:
    """Street-light poles near both curbs (a cylinder and a lamp head), away from crossings."""
    prims: list[Primitive] = []
    half_h = layout.pole_height_m / 2.0
    for side in (-1.0, 1.0):
        x = -layout.behind_m + rng.uniform(0.0, layout.pole_spacing_m[0])
        while x < street_end_m:
            if all(abs(x - c) > 2.0 * layout.crossing_gap_half_m for c in keep_clear):
                y = side * layout.pole_y_m
                prims.append(
                    make_primitive(
                        Shape.CYLINDER,
                        np.array([x, y, half_h]),
                        np.array([layout.pole_radius_m, layout.pole_radius_m, half_h]),
                        Material.POLE,
                        POLE_COLOR,
                    )
                )
                arm = layout.lamp_arm_m
                prims.append(
                    _box(
                        (x, y - side * arm, layout.pole_height_m - layout.lamp_half_height_m),
                        (layout.lamp_half_width_m, arm, layout.lamp_half_height_m),
                        Material.LAMP,
                        POLE_COLOR,
                        secondary=LAMP_COLOR,
                    )
                )
            x += rng.uniform(*layout.pole_spacing_m)
    return prims


def carve_gaps(
    cars: list[FloatArray], crossings: list[tuple[float, float]], dims: CarDims
) -> list[FloatArray]:
    """Parked cars minus those overlapping a crossing (x, half width) on the street."""
    kept = []
    for car in cars:
        if all(abs(car[0] - x) > dims.length / 2.0 + half for x, half in crossings):
            kept.append(car)
    return kept


# --- the ego vehicle ------------------------------------------------------------------------


def ego_position(t_s: float, layout: StreetLayout) -> FloatArray:
    """(3,) world position of base_link (rear axle, on the ground) at time `t_s`."""
    return np.array([layout.ego_speed_mps * t_s, layout.ego_y_m, 0.0])
