"""A spinning LiDAR ray-cast analytically against the same primitives the camera renders.

Beams at evenly spaced elevations, fired every `azimuth_step_deg` over 360 degrees; the whole
revolution is taken at the scan's stamp (no motion during the spin). Each ray keeps its nearest
hit (ground plane or primitive) within [min_range, max_range]; a random `dropout` fraction of
returns is lost and the range of the rest gets Gaussian noise. Points are in the LiDAR frame
(x forward, y left, z up) in azimuth-major firing order, on a grid of `point_quantum_m` (like the
few-millimetre range resolution of real scanners, well below the range noise; it also lets the
log compress); intensity is the surface's albedo times the cosine of the incidence angle, in
`intensity_levels` steps.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mcaptools.sim.camera import GroundAlbedo
from mcaptools.sim.geometry import Primitive, intersect, local_normals
from mcaptools.sim.materials import albedo
from mcaptools.types import Float32Array, FloatArray, IntArray

_NO_HIT = -1
#: `LidarReturns.primitive` of points on the ground plane.
GROUND_HIT = -2


@dataclass(frozen=True)
class LidarModel:
    """Scan pattern, range limits, noise and mount (base_link, metres) of the spinning LiDAR."""

    beams: int = 32
    elevation_min_deg: float = -25.0
    elevation_max_deg: float = 15.0
    azimuth_step_deg: float = 0.35
    min_range_m: float = 0.5
    max_range_m: float = 80.0
    range_noise_m: float = 0.02
    dropout: float = 0.03
    point_quantum_m: float = 1.0 / 128.0
    intensity_levels: int = 255
    mount_m: tuple[float, float, float] = (1.2, 0.0, 1.9)

    def elevations(self) -> FloatArray:
        """(beams,) beam elevations in radians, ascending."""
        return np.radians(np.linspace(self.elevation_min_deg, self.elevation_max_deg, self.beams))

    def azimuths(self) -> FloatArray:
        """(columns,) firing azimuths in radians, from -pi (behind) counter-clockwise."""
        columns = round(360.0 / self.azimuth_step_deg)
        az: FloatArray = -np.pi + np.arange(columns, dtype=np.float64) * (2.0 * np.pi / columns)
        return az

    def ray_directions(self) -> FloatArray:
        """(beams, columns, 3) unit ray directions in the LiDAR frame."""
        el = self.elevations()[:, None]
        az = self.azimuths()[None, :]
        return np.stack(
            np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)),
            axis=2,
        )

    def base_from_lidar(self) -> FloatArray:
        """(4, 4) transform of LiDAR-frame points into base_link (axes aligned)."""
        m = np.eye(4)
        m[:3, 3] = self.mount_m
        return m


@dataclass(frozen=True)
class LidarReturns:
    """One scan: `points` (N, 3) float32 in the LiDAR frame, `intensity` (N,) float32 in 0..1,
    `object_id` (N,) the pedestrian each point hit (0 = scenery or ground), `primitive` (N,)
    the index of the primitive hit (GROUND_HIT for the ground)."""

    points: Float32Array
    intensity: Float32Array
    object_id: IntArray
    primitive: IntArray


def cast_scan(
    lidar: LidarModel,
    world_from_lidar: FloatArray,
    primitives: Sequence[Primitive],
    ground: GroundAlbedo,
    rng: np.random.Generator,
) -> LidarReturns:
    """Ray-cast one revolution against the ground and `primitives`."""
    local_dirs = lidar.ray_directions()
    rot, origin = world_from_lidar[:3, :3], world_from_lidar[:3, 3]
    dirs = local_dirs @ rot.T
    t, index = _ground_hits(dirs, origin, lidar.max_range_m)
    for i in _in_range(lidar, world_from_lidar, primitives):
        _cast_one(lidar, world_from_lidar, primitives[i], i, dirs, t, index)
    # azimuth-major firing order: every beam of one azimuth, then the next azimuth
    t, index = t.T.reshape(-1), index.T.reshape(-1)
    dirs, local_dirs = dirs.transpose(1, 0, 2).reshape(-1, 3), local_dirs.transpose(1, 0, 2)
    local_flat = local_dirs.reshape(-1, 3)
    keep = (index != _NO_HIT) & (t >= lidar.min_range_m) & (t <= lidar.max_range_m)
    keep &= rng.uniform(size=t.shape) >= lidar.dropout
    noise = rng.normal(0.0, lidar.range_noise_m, size=t.shape)
    hits = np.flatnonzero(keep)
    intensity = _intensity(
        dirs[hits], origin + dirs[hits] * t[hits, None], index[hits], primitives, ground
    )
    measured = t[hits] + noise[hits]
    ped_ids = np.array([p.object_id for p in primitives], dtype=np.int64)
    hit_index = index[hits]
    points = local_flat[hits] * measured[:, None]
    points = np.round(points / lidar.point_quantum_m) * lidar.point_quantum_m
    levels = lidar.intensity_levels
    return LidarReturns(
        points=points.astype(np.float32),
        intensity=(np.round(intensity * levels) / levels).astype(np.float32),
        object_id=np.where(hit_index >= 0, ped_ids[np.maximum(hit_index, 0)], 0),
        primitive=hit_index,
    )


def _ground_hits(
    dirs: FloatArray, origin: FloatArray, max_range_m: float
) -> tuple[FloatArray, IntArray]:
    dz = dirs[:, :, 2]
    with np.errstate(divide="ignore"):
        t = np.where(dz < 0.0, -origin[2] / dz, np.inf)
    hit = t <= max_range_m
    return np.where(hit, t, np.inf), np.where(hit, GROUND_HIT, _NO_HIT).astype(np.int64)


def _in_range(
    lidar: LidarModel, world_from_lidar: FloatArray, primitives: Sequence[Primitive]
) -> list[int]:
    centres = np.array([p.center for p in primitives])
    radii = np.array([p.bounding_radius() for p in primitives])
    dist = np.linalg.norm(centres - world_from_lidar[:3, 3], axis=1)
    return [int(i) for i in np.flatnonzero(dist - radii < lidar.max_range_m)]


def _cast_one(
    lidar: LidarModel,
    world_from_lidar: FloatArray,
    prim: Primitive,
    prim_index: int,
    dirs: FloatArray,
    t: FloatArray,
    index: IntArray,
) -> None:
    """Intersect the rays in `prim`'s angular window and keep nearer hits in `t`, `index`."""
    rows, cols = _angular_window(lidar, world_from_lidar, prim)
    if len(rows) == 0 or len(cols) == 0:
        return
    sel = np.ix_(rows, cols)
    hit_t = intersect(prim, world_from_lidar[:3, 3], dirs[sel].reshape(-1, 3)).reshape(
        len(rows), len(cols)
    )
    current = t[sel]
    nearer = hit_t < current
    t[sel] = np.where(nearer, hit_t, current)
    index[sel] = np.where(nearer, prim_index, index[sel])


def _angular_window(
    lidar: LidarModel, world_from_lidar: FloatArray, prim: Primitive
) -> tuple[IntArray, IntArray]:
    """Beam rows and azimuth columns whose rays may meet `prim`'s bounding sphere."""
    rot, origin = world_from_lidar[:3, :3], world_from_lidar[:3, 3]
    c = (prim.center - origin) @ rot
    dist = float(np.linalg.norm(c))
    radius = prim.bounding_radius()
    elevations = lidar.elevations()
    columns = len(lidar.azimuths())
    all_cols = np.arange(columns)
    if dist <= radius:
        return np.arange(lidar.beams), all_cols
    half = float(np.arcsin(radius / dist))
    el_c = float(np.arcsin(c[2] / dist))
    rows = np.flatnonzero((elevations >= el_c - half) & (elevations <= el_c + half))
    cos_el = np.cos(el_c)
    if np.sin(half) >= cos_el * 0.999:
        return rows, all_cols
    half_az = float(np.arcsin(np.sin(half) / cos_el))
    step = 2.0 * np.pi / columns
    az_c = float(np.arctan2(c[1], c[0]))
    first = int(np.floor((az_c - half_az + np.pi) / step))
    last = int(np.ceil((az_c + half_az + np.pi) / step))
    return rows, np.arange(first, last + 1) % columns


def _intensity(
    dirs: FloatArray,
    points: FloatArray,
    index: IntArray,
    primitives: Sequence[Primitive],
    ground: GroundAlbedo,
) -> FloatArray:
    """(N,) albedo (mean over RGB) times |cos incidence| at each hit."""
    out = np.zeros(len(index))
    on_ground = index == GROUND_HIT
    out[on_ground] = ground(points[on_ground, 0], points[on_ground, 1]).mean(axis=1) * np.abs(
        dirs[on_ground, 2]
    )
    for value in np.unique(index[index >= 0]):
        sel = np.flatnonzero(index == value)
        prim = primitives[int(value)]
        p_local = prim.to_local(points[sel])
        n_local = local_normals(prim, p_local)
        cos_inc = np.abs(np.einsum("ij,ij->i", n_local @ prim.rotation.T, dirs[sel]))
        out[sel] = albedo(prim, p_local, n_local).mean(axis=1) * cos_inc
    return np.clip(out, 0.0, 1.0)
