"""Pedestrians: appearance, motion along waypoints (yielding to the ego) and a walking gait.

A pedestrian is posed each instant as 17 ellipsoids (pelvis, abdomen, chest, neck, head, upper arms,
forearms, hands, thighs, shins, feet) in its local frame (x forward along its heading, y left,
z up, origin on the ground under the pelvis). Legs swing with the gait phase (2 pi per stride,
following the distance walked, so feet do not slide), knees flex in the swing phase, arms swing
opposite to the legs, and the pelvis rides at the height that keeps the lower foot on the ground.
Swing amplitude follows speed: a standing pedestrian stands straight.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from mcaptools.sim.geometry import (
    Material,
    Primitive,
    Shape,
    make_primitive,
    rotation_x,
    rotation_y,
    rotation_z,
)
from mcaptools.sim.scene import StreetLayout, ego_position
from mcaptools.types import FloatArray

SHIRT_COLORS = np.array(
    [
        [0.72, 0.1, 0.1],
        [0.1, 0.16, 0.42],
        [0.88, 0.88, 0.85],
        [0.15, 0.45, 0.22],
        [0.9, 0.72, 0.15],
        [0.45, 0.45, 0.47],
        [0.08, 0.08, 0.09],
        [0.9, 0.45, 0.1],
        [0.45, 0.2, 0.55],
        [0.45, 0.65, 0.85],
    ]
)
TROUSER_COLORS = np.array(
    [
        [0.14, 0.2, 0.38],
        [0.07, 0.07, 0.08],
        [0.55, 0.48, 0.32],
        [0.33, 0.33, 0.36],
        [0.32, 0.22, 0.14],
    ]
)
SKIN_COLORS = np.array(
    [[0.94, 0.77, 0.64], [0.85, 0.63, 0.48], [0.62, 0.42, 0.3], [0.4, 0.26, 0.18]]
)
HAIR_COLORS = np.array([[0.05, 0.04, 0.03], [0.3, 0.18, 0.08], [0.8, 0.65, 0.35], [0.6, 0.6, 0.6]])
SHOE_COLORS = np.array([[0.07, 0.06, 0.06], [0.85, 0.85, 0.85], [0.3, 0.2, 0.12]])


class Behaviour(Enum):
    """What a pedestrian does in the log."""

    SIDEWALK = "sidewalk"
    CROSS_BEHIND_CAR = "cross_behind_car"
    PAIR = "pair"
    CROSSWALK = "crosswalk"
    STANDING = "standing"


@dataclass(frozen=True)
class Appearance:
    """Body size and clothing of a pedestrian (colours (3,) albedo in 0..1)."""

    height_m: float
    shirt: FloatArray
    trousers: FloatArray
    skin: FloatArray
    hair: FloatArray
    shoes: FloatArray
    long_sleeves: bool


@dataclass(frozen=True)
class PedestrianPlan:
    """A pedestrian's route: wait until `start_s`, then walk the `waypoints` (K, 2) at `speed`."""

    ped_id: int
    behaviour: Behaviour
    appearance: Appearance
    waypoints: FloatArray
    speed_mps: float
    start_s: float


@dataclass(frozen=True)
class GaitConfig:
    """Walking gait of a 1.75 m adult; lengths scale with the pedestrian's height."""

    reference_height_m: float = 1.75
    stride_m: float = 1.4
    hip_swing_rad: float = 0.42
    knee_flex_rad: float = 0.8
    knee_rest_rad: float = 0.06
    arm_swing_ratio: float = 0.75
    elbow_rest_rad: float = 0.15
    elbow_flex_rad: float = 0.4
    accel_mps2: float = 2.0
    sim_step_s: float = 0.02


@dataclass(frozen=True)
class PedestrianTrack:
    """A pedestrian's motion sampled every `step_s`: xy (T, 2), heading, speed, gait phase (T,)."""

    plan: PedestrianPlan
    step_s: float
    xy: FloatArray
    heading: FloatArray
    speed: FloatArray
    phase: FloatArray

    def state(self, t_s: float) -> tuple[FloatArray, float, float, float]:
        """(xy, heading, speed, phase) at time `t_s`, interpolated between samples."""
        f = np.clip(t_s / self.step_s, 0.0, len(self.xy) - 1.0)
        i = min(int(np.floor(f)), len(self.xy) - 2)
        w = f - i
        xy = (1.0 - w) * self.xy[i] + w * self.xy[i + 1]
        h0, h1 = self.heading[i], self.heading[i + 1]
        dh = np.arctan2(np.sin(h1 - h0), np.cos(h1 - h0))
        return (
            xy,
            float(h0 + w * dh),
            float((1.0 - w) * self.speed[i] + w * self.speed[i + 1]),
            float((1.0 - w) * self.phase[i] + w * self.phase[i + 1]),
        )


def random_appearance(rng: np.random.Generator, height_range: tuple[float, float]) -> Appearance:
    """Random height and clothes from the palettes."""

    def pick(palette: FloatArray) -> FloatArray:
        colour: FloatArray = np.clip(
            palette[rng.integers(len(palette))] * rng.uniform(0.85, 1.1), 0.0, 1.0
        )
        return colour

    return Appearance(
        height_m=float(rng.uniform(*height_range)),
        shirt=pick(SHIRT_COLORS),
        trousers=pick(TROUSER_COLORS),
        skin=pick(SKIN_COLORS),
        hair=pick(HAIR_COLORS),
        shoes=pick(SHOE_COLORS),
        long_sleeves=bool(rng.uniform() < 0.5),
    )


def _blocked(
    pos: FloatArray, nxt: FloatArray, t_s: float, layout: StreetLayout, clearance_m: float
) -> bool:
    """Whether stepping from `pos` to `nxt` enters the ego's lane while the ego is close."""
    lane_half = layout.ego_half_width_m + clearance_m
    entering = abs(nxt[1] - layout.ego_y_m) < lane_half and abs(pos[1] - layout.ego_y_m) >= (
        lane_half - 1e-9
    )
    if not entering:
        return False
    ego_x = ego_position(t_s, layout)[0]
    front = ego_x + layout.ego_front_m
    rear = ego_x + layout.ego_front_m - layout.ego_length_m
    return bool(rear - clearance_m < pos[0] < front + PEDESTRIAN_YIELD_DISTANCE_M)


#: A crossing pedestrian waits at the lane edge while the ego's front is this close (metres).
PEDESTRIAN_YIELD_DISTANCE_M = 18.0
#: Lateral clearance a pedestrian keeps from the ego's side (metres).
PEDESTRIAN_CLEARANCE_M = 0.8


def simulate_track(
    plan: PedestrianPlan, duration_s: float, layout: StreetLayout, gait: GaitConfig
) -> PedestrianTrack:
    """Step the pedestrian along its waypoints, yielding to the ego, with its gait phase."""
    n = int(np.ceil(duration_s / gait.sim_step_s)) + 2
    dt = gait.sim_step_s
    scale = plan.appearance.height_m / gait.reference_height_m
    xy = np.zeros((n, 2))
    heading = np.zeros(n)
    speed = np.zeros(n)
    phase = np.zeros(n)
    pos = plan.waypoints[0].astype(np.float64).copy()
    target = 1
    v = 0.0
    dist = 0.0
    yaw = _heading_to(pos, plan.waypoints[min(1, len(plan.waypoints) - 1)], 0.0)
    for k in range(n):
        t = k * dt
        xy[k], heading[k], speed[k] = pos, yaw, v
        phase[k] = 2.0 * np.pi * dist / (gait.stride_m * scale)
        if target >= len(plan.waypoints):
            v = max(0.0, v - gait.accel_mps2 * dt)
            continue
        goal = plan.waypoints[target]
        yaw = _heading_to(pos, goal, yaw)
        want = plan.speed_mps if t >= plan.start_s else 0.0
        step_dir = goal - pos
        remaining = float(np.linalg.norm(step_dir))
        probe = pos + step_dir / max(remaining, 1e-9) * max(v * dt, 0.05)
        if want > 0.0 and _blocked(pos, probe, t, layout, PEDESTRIAN_CLEARANCE_M):
            want = 0.0
        v = float(np.clip(want, v - gait.accel_mps2 * dt, v + gait.accel_mps2 * dt))
        step = v * dt
        if step >= remaining:
            pos = goal.astype(np.float64).copy()
            target += 1
            step = remaining
        else:
            pos = pos + step_dir / remaining * step
        dist += step
    return PedestrianTrack(plan, dt, xy, heading, speed, phase)


def _heading_to(pos: FloatArray, goal: FloatArray, default: float) -> float:
    delta = goal - pos
    if float(np.hypot(delta[0], delta[1])) < 1e-6:
        return default
    return float(np.arctan2(delta[1], delta[0]))


@dataclass(frozen=True)
class PosedPedestrian:
    """A pedestrian at one instant: its ellipsoids (world) and its torso centre (3,) (world)."""

    ped_id: int
    parts: tuple[Primitive, ...]
    centre: FloatArray


@dataclass(frozen=True)
class BodyDims:
    """Joint positions and ellipsoid semi-axes of a 1.75 m adult, metres (local frame:
    x forward, y left, z up, origin on the ground under the pelvis)."""

    pelvis: tuple[float, float, float] = (0.11, 0.165, 0.1)
    pelvis_above_hip: float = 0.03
    abdomen: tuple[float, float, float] = (0.105, 0.155, 0.16)
    abdomen_above_hip: float = 0.2
    chest: tuple[float, float, float] = (0.125, 0.195, 0.18)
    chest_above_hip: float = 0.38
    torso_above_hip: float = 0.3
    neck: tuple[float, float, float] = (0.05, 0.05, 0.07)
    neck_above_hip: float = 0.6
    head: tuple[float, float, float] = (0.1, 0.085, 0.115)
    head_above_hip: float = 0.72
    shoulder_y: float = 0.19
    shoulder_above_hip: float = 0.51
    arm_abduction_rad: float = 0.09
    upper_arm_len: float = 0.29
    upper_arm: tuple[float, float, float] = (0.052, 0.052, 0.16)
    forearm_len: float = 0.26
    forearm: tuple[float, float, float] = (0.04, 0.04, 0.14)
    hand: tuple[float, float, float] = (0.045, 0.03, 0.06)
    hip_y: float = 0.09
    thigh_len: float = 0.44
    thigh: tuple[float, float, float] = (0.075, 0.075, 0.235)
    shin_len: float = 0.42
    shin: tuple[float, float, float] = (0.058, 0.058, 0.225)
    foot: tuple[float, float, float] = (0.12, 0.05, 0.045)
    foot_forward: float = 0.05
    ankle_z: float = 0.0675


@dataclass
class _BodyBuilder:
    """Collects a pedestrian's ellipsoids in its local frame, then places them in the world."""

    scale: float
    parts: list[tuple[FloatArray, FloatArray, FloatArray, Material, FloatArray, FloatArray]] = (
        field(default_factory=list)
    )

    def add(
        self,
        center: FloatArray,
        semi: tuple[float, float, float],
        rot: FloatArray,
        material: Material,
        color: FloatArray,
        secondary: FloatArray | None = None,
    ) -> None:
        second = np.zeros(3) if secondary is None else secondary
        self.parts.append((center, np.array(semi) * self.scale, rot, material, color, second))


def _limb_dir(angle: float, abduction: float, side: float) -> FloatArray:
    """Unit direction of a limb hanging from its joint, swung `angle` forward (local frame)."""
    down = np.array([np.sin(angle), 0.0, -np.cos(angle)])
    limb: FloatArray = rotation_x(side * abduction) @ down
    return limb


def pose_pedestrian(
    plan: PedestrianPlan,
    xy: FloatArray,
    heading: float,
    speed_mps: float,
    phase: float,
    body: BodyDims,
    gait: GaitConfig,
) -> PosedPedestrian:
    """The pedestrian's 17 ellipsoids (world frame) at one instant of its walk."""
    app = plan.appearance
    s = app.height_m / gait.reference_height_m
    amp = float(np.clip(speed_mps / max(plan.speed_mps, 1e-6), 0.0, 1.0))
    b = _BodyBuilder(scale=s)
    legs = {}
    for side in (1.0, -1.0):  # left, right
        hip_angle = side * amp * gait.hip_swing_rad * np.sin(phase)
        swing = max(0.0, np.cos(phase) * side) ** 2
        knee = gait.knee_rest_rad + amp * gait.knee_flex_rad * swing
        legs[side] = (hip_angle, hip_angle - knee)
    drop = {
        side: s * (body.thigh_len * np.cos(a) + body.shin_len * np.cos(k))
        for side, (a, k) in legs.items()
    }
    hip_z = max(drop.values()) + body.ankle_z * s
    for side, (hip_angle, shin_angle) in legs.items():
        hip = np.array([0.0, side * body.hip_y * s, hip_z])
        thigh_dir = _limb_dir(hip_angle, 0.0, side)
        knee_pos = hip + thigh_dir * body.thigh_len * s
        shin_dir = _limb_dir(shin_angle, 0.0, side)
        ankle = knee_pos + shin_dir * body.shin_len * s
        b.add(
            hip + thigh_dir * body.thigh_len * s / 2.0,
            body.thigh,
            _limb_rot(hip_angle),
            Material.CLOTH,
            app.trousers,
        )
        b.add(
            knee_pos + shin_dir * body.shin_len * s / 2.0,
            body.shin,
            _limb_rot(shin_angle),
            Material.CLOTH,
            app.trousers,
        )
        foot_c = ankle + np.array([body.foot_forward * s, 0.0, -body.foot[2] * s * 0.5])
        b.add(foot_c, body.foot, np.eye(3), Material.SHOE, app.shoes)
    _add_upper_body(b, app, hip_z, amp, phase, body, gait)
    centre = np.array([xy[0], xy[1], hip_z + body.torso_above_hip * s])
    return PosedPedestrian(plan.ped_id, tuple(_place(b, plan, xy, heading)), centre)


def _limb_rot(angle: float) -> FloatArray:
    """Rotation taking local z to the limb's axis (a pitch about y)."""
    return rotation_y(-angle)


def _add_upper_body(
    b: _BodyBuilder,
    app: Appearance,
    hip_z: float,
    amp: float,
    phase: float,
    body: BodyDims,
    gait: GaitConfig,
) -> None:
    s = b.scale
    eye = np.eye(3)
    for above, semi, colour in (
        (body.pelvis_above_hip, body.pelvis, app.trousers),
        (body.abdomen_above_hip, body.abdomen, app.shirt),
        (body.chest_above_hip, body.chest, app.shirt),
    ):
        b.add(np.array([0.0, 0.0, hip_z + above * s]), semi, eye, Material.CLOTH, colour)
    b.add(
        np.array([0.0, 0.0, hip_z + body.neck_above_hip * s]),
        body.neck,
        eye,
        Material.SKIN,
        app.skin,
    )
    b.add(
        np.array([0.01 * s, 0.0, hip_z + body.head_above_hip * s]),
        body.head,
        eye,
        Material.HEAD,
        app.skin,
        app.hair,
    )
    forearm_color = app.shirt if app.long_sleeves else app.skin
    for side in (1.0, -1.0):
        arm_angle = -side * amp * gait.arm_swing_ratio * gait.hip_swing_rad * np.sin(phase)
        elbow = gait.elbow_rest_rad + gait.elbow_flex_rad * amp * max(0.0, arm_angle) / max(
            gait.hip_swing_rad, 1e-6
        )
        shoulder = np.array([0.0, side * body.shoulder_y * s, hip_z + body.shoulder_above_hip * s])
        up_dir = _limb_dir(arm_angle, body.arm_abduction_rad, side)
        up_rot = rotation_x(side * body.arm_abduction_rad) @ _limb_rot(arm_angle)
        elbow_pos = shoulder + up_dir * body.upper_arm_len * s
        fore_angle = arm_angle + elbow
        fore_dir = _limb_dir(fore_angle, body.arm_abduction_rad, side)
        fore_rot = rotation_x(side * body.arm_abduction_rad) @ _limb_rot(fore_angle)
        wrist = elbow_pos + fore_dir * body.forearm_len * s
        b.add(
            shoulder + up_dir * body.upper_arm_len * s / 2.0,
            body.upper_arm,
            up_rot,
            Material.CLOTH,
            app.shirt,
        )
        b.add(
            elbow_pos + fore_dir * body.forearm_len * s / 2.0,
            body.forearm,
            fore_rot,
            Material.CLOTH if app.long_sleeves else Material.SKIN,
            forearm_color,
        )
        b.add(wrist + fore_dir * body.hand[2] * s, body.hand, fore_rot, Material.SKIN, app.skin)


def _place(
    b: _BodyBuilder, plan: PedestrianPlan, xy: FloatArray, heading: float
) -> list[Primitive]:
    yaw = rotation_z(heading)
    origin = np.array([xy[0], xy[1], 0.0])
    return [
        make_primitive(
            Shape.ELLIPSOID,
            yaw @ center + origin,
            semi,
            material,
            color,
            rotation=yaw @ rot,
            secondary=second,
            object_id=plan.ped_id,
        )
        for center, semi, rot, material, color, second in b.parts
    ]
