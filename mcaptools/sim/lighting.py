"""Lighting of the rendered image: day, dusk and night.

Light on a surface = hemispheric ambient (sky light, brighter on upward faces) + a directional
sun + the ego's two low-beam headlights (see `Headlights`); colour = albedo * light + emitted
light (lit windows, lamp heads), blended into haze with distance, through a film-like tone
curve (1 - exp(-exposure * x)), plus sensor noise (read and shot noise) that matters at night.
No shadows are cast.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mcaptools.errors import UsageError
from mcaptools.types import FloatArray, UInt8Array


@dataclass(frozen=True)
class Surfaces:
    """Per pixel (H, W, 3): `albedo`, `emission` (light given off), world `normals`, `points`."""

    albedo: FloatArray
    emission: FloatArray
    normals: FloatArray
    points: FloatArray


@dataclass(frozen=True)
class Headlights:
    """Two low-beam lamps on the ego's front (base_link positions in metres, angles in degrees).

    The beam is `half_width_deg` wide (soft edge `edge_deg`), cut off above the lamps' horizon
    (light there is `above_cutoff` of full), and falls off with distance d as
    1 / (1 + (d / `falloff_m`)^2): the inverse square law, softened near the lamps where the
    beam spreads over the road. `intensity` is the light on a surface facing a lamp at d = 0.
    Surfaces turned away still catch `ambient_share` of it (light bounced off the road).
    """

    positions_m: tuple[tuple[float, float, float], ...] = ((3.7, 0.7, 0.7), (3.7, -0.7, 0.7))
    half_width_deg: float = 30.0
    edge_deg: float = 20.0
    cutoff_deg: float = 1.5
    above_cutoff: float = 0.35
    falloff_m: float = 11.0
    intensity: float = 0.75
    ambient_share: float = 0.3


@dataclass(frozen=True)
class LightingModel:
    """One lighting condition. Colours are RGB in 0..1 (light and sky), distances metres."""

    name: str
    ambient: tuple[float, float, float]
    sun: tuple[float, float, float]
    sun_direction: tuple[float, float, float]
    sky_zenith: tuple[float, float, float]
    sky_horizon: tuple[float, float, float]
    fog_distance_m: float
    headlights_on: bool
    lit_windows: float
    exposure: float
    read_noise: float
    shot_noise: float
    headlights: Headlights = Headlights()
    ambient_up_bias: float = 0.3


LIGHTING_MODELS = {
    "day": LightingModel(
        name="day",
        ambient=(0.62, 0.64, 0.68),
        sun=(0.62, 0.6, 0.55),
        sun_direction=(-0.35, 0.45, 0.82),
        sky_zenith=(0.33, 0.53, 0.84),
        sky_horizon=(0.74, 0.83, 0.93),
        fog_distance_m=350.0,
        headlights_on=False,
        lit_windows=0.0,
        exposure=1.5,
        read_noise=0.002,
        shot_noise=0.003,
    ),
    "dusk": LightingModel(
        name="dusk",
        ambient=(0.26, 0.22, 0.28),
        sun=(0.55, 0.3, 0.14),
        sun_direction=(0.85, -0.45, 0.12),
        sky_zenith=(0.17, 0.18, 0.36),
        sky_horizon=(0.86, 0.5, 0.3),
        fog_distance_m=220.0,
        headlights_on=True,
        lit_windows=0.2,
        exposure=1.6,
        read_noise=0.005,
        shot_noise=0.008,
    ),
    "night": LightingModel(
        name="night",
        ambient=(0.012, 0.014, 0.022),
        sun=(0.0, 0.0, 0.0),
        sun_direction=(0.0, 0.0, 1.0),
        sky_zenith=(0.008, 0.01, 0.025),
        sky_horizon=(0.03, 0.03, 0.045),
        fog_distance_m=160.0,
        headlights_on=True,
        lit_windows=0.3,
        exposure=2.0,
        read_noise=0.01,
        shot_noise=0.015,
    ),
}


def lighting_model(name: str) -> LightingModel:
    """The named lighting condition ("day", "dusk", "night")."""
    try:
        return LIGHTING_MODELS[name]
    except KeyError as err:
        choices = ", ".join(sorted(LIGHTING_MODELS))
        raise UsageError(f"simulate: unknown lighting {name!r}; use one of {choices}") from err


def shade(
    lighting: LightingModel,
    surfaces: Surfaces,
    hit: FloatArray,
    rays: FloatArray,
    origin: FloatArray,
    world_from_base: FloatArray,
    rng: np.random.Generator,
) -> UInt8Array:
    """The final (H, W, 3) uint8 image: lit surfaces where `hit` (H, W), sky elsewhere."""
    n = surfaces.normals
    up = n[:, :, 2:3]
    light = np.asarray(lighting.ambient) * (1.0 + lighting.ambient_up_bias * (up - 0.5))
    sun_dir = np.asarray(lighting.sun_direction) / np.linalg.norm(lighting.sun_direction)
    light = light + np.asarray(lighting.sun) * np.clip(n @ sun_dir, 0.0, None)[:, :, None]
    if lighting.headlights_on:
        light = light + _headlight(lighting.headlights, surfaces, world_from_base)[:, :, None]
    colour = surfaces.albedo * light + surfaces.emission
    colour = 1.0 - np.exp(-lighting.exposure * colour)
    distance = np.linalg.norm(surfaces.points - origin, axis=2)
    haze = np.exp(-distance / lighting.fog_distance_m)[:, :, None]
    sky = _sky(lighting, rays)
    colour = colour * haze + np.asarray(lighting.sky_horizon) * (1.0 - haze)
    image = np.where(np.asarray(hit)[:, :, None], colour, sky)
    sigma = lighting.read_noise + lighting.shot_noise * np.sqrt(np.clip(image, 0.0, 1.0))
    image = image + sigma * rng.standard_normal(image.shape)
    out: UInt8Array = np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)
    return out


def _headlight(lamps: Headlights, surfaces: Surfaces, world_from_base: FloatArray) -> FloatArray:
    """(H, W) light from the ego's headlights on each surface."""
    rot, trans = world_from_base[:3, :3], world_from_base[:3, 3]
    total = np.zeros(surfaces.points.shape[:2])
    for pos in lamps.positions_m:
        lamp = rot @ np.asarray(pos) + trans
        ray = (surfaces.points - lamp) @ rot  # lamp -> surface in the vehicle's axes
        dist = np.maximum(np.linalg.norm(ray, axis=2), 1e-6)
        ahead = np.maximum(ray[:, :, 0], 1e-6)
        side_deg = np.degrees(np.arctan2(np.abs(ray[:, :, 1]), ahead))
        down_deg = np.degrees(np.arctan2(-ray[:, :, 2], np.hypot(ahead, ray[:, :, 1])))
        beam = _smooth((lamps.half_width_deg + lamps.edge_deg - side_deg) / lamps.edge_deg)
        beam = beam * (ray[:, :, 0] > 0.0)
        cut = lamps.above_cutoff + (1.0 - lamps.above_cutoff) * _smooth(
            (down_deg + lamps.cutoff_deg) / lamps.cutoff_deg
        )
        facing = np.clip(-np.einsum("ijk,ijk->ij", surfaces.normals, ray @ rot.T) / dist, 0, 1)
        facing = lamps.ambient_share + (1.0 - lamps.ambient_share) * facing
        falloff = 1.0 / (1.0 + (dist / lamps.falloff_m) ** 2)
        total += lamps.intensity * beam * cut * facing * falloff
    return total


def _smooth(x: FloatArray) -> FloatArray:
    """Smoothstep of x clipped to [0, 1]."""
    c = np.clip(x, 0.0, 1.0)
    return c * c * (3.0 - 2.0 * c)


def _sky(lighting: LightingModel, rays: FloatArray) -> FloatArray:
    """(H, W, 3) sky colour by the elevation of each pixel's ray."""
    elevation = np.clip(rays[:, :, 2] / np.linalg.norm(rays, axis=2), 0.0, 1.0) ** 0.6
    zenith = np.asarray(lighting.sky_zenith)
    horizon = np.asarray(lighting.sky_horizon)
    sky: FloatArray = horizon + (zenith - horizon) * elevation[:, :, None]
    return sky
