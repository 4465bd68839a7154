"""Surface appearance: albedo textures (facade windows, car glass, hair, road markings) and light
sources inside the scene (lit windows, street-lamp heads). Used by the camera for colour and
by the LiDAR for intensity, so both see the same surfaces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mcaptools.sim.geometry import Material, Primitive
from mcaptools.sim.scene import StreetLayout
from mcaptools.types import FloatArray

BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class FacadeConfig:
    """Window grid of building facades (metres)."""

    floor_height_m: float = 3.2
    bay_width_m: float = 2.8
    window_sill_m: float = 0.9
    window_top_m: float = 2.3
    window_inset_m: float = 0.6
    window_width_m: float = 1.4
    shop_sill_m: float = 0.4
    shop_top_m: float = 2.6
    shop_inset_m: float = 0.3
    shop_width_m: float = 2.2
    slab_band_m: float = 0.18
    slab_shade: float = 0.8
    edge_margin_m: float = 0.5
    roof_color: tuple[float, float, float] = (0.3, 0.3, 0.31)
    lit_color: tuple[float, float, float] = (1.0, 0.82, 0.5)


@dataclass(frozen=True)
class GroundConfig:
    """Colours and markings of the ground (metres, albedo in 0..1)."""

    asphalt: tuple[float, float, float] = (0.3, 0.3, 0.32)
    parking: tuple[float, float, float] = (0.34, 0.34, 0.35)
    marking: tuple[float, float, float] = (0.85, 0.85, 0.82)
    curb: tuple[float, float, float] = (0.62, 0.62, 0.6)
    sidewalk: tuple[float, float, float] = (0.56, 0.54, 0.5)
    joint: tuple[float, float, float] = (0.44, 0.43, 0.4)
    lot: tuple[float, float, float] = (0.4, 0.37, 0.33)
    centre_half_width_m: float = 0.08
    dash_period_m: float = 9.0
    dash_length_m: float = 3.0
    edge_line_width_m: float = 0.13
    curb_width_m: float = 0.2
    tile_m: float = 1.5
    joint_m: float = 0.05
    zebra_period_m: float = 1.0


FACADE = FacadeConfig()
GROUND = GroundConfig()
#: Fraction of the width of a car's cabin side taken by the front and rear pillars.
CABIN_PILLAR_M = 0.12
#: A tyre's hub cap radius relative to the tyre radius.
HUB_RATIO = 0.55
HUB_COLOR = np.array([0.55, 0.55, 0.57])
BUMPER_HEIGHT_M = 0.12
BUMPER_COLOR = np.array([0.12, 0.12, 0.12])
CABIN_ROOF_EDGE_M = 0.07
CABIN_SILL_M = 0.04
CAR_LAMP_WIDTH_M = 0.35
CAR_LAMP_HEIGHT_M = 0.14
CAR_LAMP_DROP_M = 0.1
#: Light a street lamp's underside gives off, relative to its colour.
LAMP_GLOW = 2.0
HEAD_LAMP_COLOR = np.array([0.92, 0.92, 0.85])
TAIL_LAMP_COLOR = np.array([0.7, 0.05, 0.04])


def albedo(prim: Primitive, p: FloatArray, n: FloatArray) -> FloatArray:
    """(N, 3) albedo at local surface points `p` with local normals `n` (both (N, 3))."""
    base = np.broadcast_to(prim.color, p.shape).copy()
    if prim.material == Material.BUILDING:
        return _facade(prim, p, n, base)
    if prim.material == Material.CAR_BODY:
        return _car_body(prim, p, n, base)
    if prim.material == Material.CAR_CABIN:
        return _cabin(prim, p, n, base)
    if prim.material == Material.TIRE:
        hub = (np.abs(n[:, 2]) > 0.5) & (np.hypot(p[:, 0], p[:, 1]) < HUB_RATIO * prim.half_size[0])
        base[hub] = HUB_COLOR
        return base
    if prim.material == Material.LAMP:
        base[n[:, 2] < -0.5] = prim.secondary
        return base
    if prim.material == Material.HEAD:
        base[_hair_mask(prim, p)] = prim.secondary
        return base
    return base


def emission(prim: Primitive, p: FloatArray, n: FloatArray, lit_fraction: float) -> FloatArray:
    """(N, 3) light a surface gives off by itself (lit windows, lamps) at `lit_fraction` of
    windows lit (0 by day)."""
    out = np.zeros(p.shape)
    if lit_fraction <= 0.0:
        return out
    if prim.material == Material.BUILDING:
        window, cell = _windows(prim, p, n)
        lit = (_hash01(cell, prim.seed) < lit_fraction) & window
        out[lit] = FACADE.lit_color
    elif prim.material == Material.LAMP:
        out[n[:, 2] < -0.5] = prim.secondary * LAMP_GLOW
    return out


def _hair_mask(prim: Primitive, p: FloatArray) -> BoolArray:
    q = p / prim.half_size
    return (q[:, 2] > 0.3) | ((q[:, 0] < -0.15) & (q[:, 2] > -0.6))


def _face_coords(prim: Primitive, p: FloatArray, n: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(along, up) coordinates on vertical faces: metres from the face's end and from the ground."""
    half = prim.half_size
    along = np.where(np.abs(n[:, 1]) > 0.5, p[:, 0] + half[0], p[:, 1] + half[1])
    up = p[:, 2] + half[2]
    return along, up


def _windows(prim: Primitive, p: FloatArray, n: FloatArray) -> tuple[BoolArray, FloatArray]:
    """Which points lie on window glass, and an integer id (N,) of each window cell."""
    along, up = _face_coords(prim, p, n)
    half = prim.half_size
    length = np.where(np.abs(n[:, 1]) > 0.5, 2.0 * half[0], 2.0 * half[1])
    floor = np.floor(up / FACADE.floor_height_m)
    z_in = up - floor * FACADE.floor_height_m
    bay = np.floor((along - FACADE.edge_margin_m) / FACADE.bay_width_m)
    a_in = along - FACADE.edge_margin_m - bay * FACADE.bay_width_m
    vertical = np.abs(n[:, 2]) < 0.5
    inside = (along > FACADE.edge_margin_m) & (along < length - FACADE.edge_margin_m)
    below_roof = up < 2.0 * half[2] - FACADE.floor_height_m * 0.5
    shop = floor == 0
    sill = np.where(shop, FACADE.shop_sill_m, FACADE.window_sill_m)
    top = np.where(shop, FACADE.shop_top_m, FACADE.window_top_m)
    inset = np.where(shop, FACADE.shop_inset_m, FACADE.window_inset_m)
    width = np.where(shop, FACADE.shop_width_m, FACADE.window_width_m)
    in_window = (z_in > sill) & (z_in < top) & (a_in > inset) & (a_in < inset + width)
    window = vertical & inside & below_roof & in_window
    face = np.argmax(np.abs(n) * [1.0, 2.0, 0.0], axis=1) * 2 + (n.sum(axis=1) > 0)
    cell = (floor * 1009 + bay) * 8 + face
    return window, cell


def _facade(prim: Primitive, p: FloatArray, n: FloatArray, base: FloatArray) -> FloatArray:
    window, _ = _windows(prim, p, n)
    _, up = _face_coords(prim, p, n)
    z_in = up - np.floor(up / FACADE.floor_height_m) * FACADE.floor_height_m
    band = (np.abs(n[:, 2]) < 0.5) & (z_in < FACADE.slab_band_m) & (up > 1.0)
    base[band] *= FACADE.slab_shade
    base[window] = prim.secondary
    base[n[:, 2] > 0.5] = FACADE.roof_color
    return base


def _car_body(prim: Primitive, p: FloatArray, n: FloatArray, base: FloatArray) -> FloatArray:
    """Body colour with a dark bumper band, head lamps at the front and tail lamps at the back."""
    half = prim.half_size
    base[p[:, 2] < -half[2] + BUMPER_HEIGHT_M] = BUMPER_COLOR
    lamp = (
        (np.abs(n[:, 0]) > 0.5)
        & (np.abs(p[:, 1]) > half[1] - CAR_LAMP_WIDTH_M)
        & (p[:, 2] > half[2] - CAR_LAMP_DROP_M - CAR_LAMP_HEIGHT_M)
        & (p[:, 2] < half[2] - CAR_LAMP_DROP_M)
    )
    base[lamp & (n[:, 0] > 0)] = HEAD_LAMP_COLOR
    base[lamp & (n[:, 0] < 0)] = TAIL_LAMP_COLOR
    return base


def _cabin(prim: Primitive, p: FloatArray, n: FloatArray, base: FloatArray) -> FloatArray:
    half = prim.half_size
    side = np.abs(n[:, 1]) > 0.5
    ends = np.abs(n[:, 0]) > 0.5
    pillar_side = (np.abs(p[:, 0]) > half[0] - CABIN_PILLAR_M) | (np.abs(p[:, 0]) < 0.05)
    pillar_end = np.abs(p[:, 1]) > half[1] - CABIN_PILLAR_M
    in_band = (p[:, 2] < half[2] - CABIN_ROOF_EDGE_M) & (p[:, 2] > -half[2] + CABIN_SILL_M)
    glass = ((side & ~pillar_side) | (ends & ~pillar_end)) & in_band
    base[glass] = prim.secondary
    return base


def _hash01(cell: FloatArray, seed: int) -> FloatArray:
    """A deterministic pseudo-random number in [0, 1) per integer cell id."""
    x = (cell.astype(np.int64) * 2654435761 + seed * 40503) & 0xFFFFFFFF
    x = ((x ^ (x >> 15)) * 2246822519) & 0xFFFFFFFF
    x = x ^ (x >> 13)
    return (x & 0xFFFF).astype(np.float64) / 65536.0


def ground_albedo(
    x: FloatArray, y: FloatArray, layout: StreetLayout, crosswalk_x: float
) -> FloatArray:
    """(N, 3) albedo of the ground at world points (x, y) (N,): road, markings, sidewalks."""
    g = GROUND
    ay = np.abs(y)
    out = np.empty((len(x), 3))
    out[:] = g.lot
    road = ay < layout.curb_m
    out[road] = g.parking
    out[ay < layout.lane_edge_m] = g.asphalt
    dash = (np.mod(x, g.dash_period_m) < g.dash_length_m) & (ay < g.centre_half_width_m)
    edge = np.abs(ay - layout.lane_edge_m) < g.edge_line_width_m / 2.0
    zebra = (
        (np.abs(x - crosswalk_x) < layout.crosswalk_half_width_m)
        & (ay < layout.lane_edge_m)
        & (np.mod(y, g.zebra_period_m) < g.zebra_period_m / 2.0)
    )
    out[dash | edge | zebra] = g.marking
    curb = (ay >= layout.curb_m) & (ay < layout.curb_m + g.curb_width_m)
    out[curb] = g.curb
    walk = (ay >= layout.curb_m + g.curb_width_m) & (ay < layout.sidewalk_outer_m)
    joint = (np.mod(x, g.tile_m) < g.joint_m) | (np.mod(ay, g.tile_m) < g.joint_m)
    out[walk] = g.sidewalk
    out[walk & joint] = g.joint
    return out
