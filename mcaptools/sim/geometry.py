"""Analytic primitives of the simulated world and their ray intersections.

The camera renderer and the LiDAR both cast rays against these shapes, so the image, the point
cloud and the ground truth describe the same geometry. A primitive has a local frame (`rotation`
maps local axes into the world, `center` is its origin) and `half_size` (3,) in that frame:

  BOX        axis-aligned in its local frame, half extents `half_size`
  ELLIPSOID  semi-axes `half_size`
  CYLINDER   axis along local z; radius `half_size[0]`, half height `half_size[2]`

Rays are `origin (3,)` plus `t * dirs (N, 3)`; intersections return `t` (N,), `inf` for a miss.
Directions need not be unit length: `t` is in units of the direction's length.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from mcaptools.types import FloatArray

#: Hits nearer than this (in units of t) are ignored: rays that start inside or on a surface.
MIN_HIT_T = 1e-6

_UNIT_CUBE_CORNERS = np.array(
    [[sx, sy, sz] for sx in (-1.0, 1.0) for sy in (-1.0, 1.0) for sz in (-1.0, 1.0)]
)


class Shape(IntEnum):
    """The kinds of analytic primitive."""

    BOX = 0
    ELLIPSOID = 1
    CYLINDER = 2


class Material(IntEnum):
    """What a surface looks like to the camera (texture) and to the LiDAR (reflectivity)."""

    PLAIN = 0
    BUILDING = 1
    CAR_BODY = 2
    CAR_CABIN = 3
    TIRE = 4
    POLE = 5
    LAMP = 6
    SKIN = 7
    HEAD = 8
    CLOTH = 9
    SHOE = 10


@dataclass(frozen=True)
class Primitive:
    """One analytic shape with its appearance.

    `center` (3,) and `rotation` (3, 3) local -> world, `half_size` (3,) (see the module
    docstring), `color` (3,) albedo in 0..1, `secondary` (3,) a second colour some materials
    use (hair on a head, window glass on a facade), `object_id` the pedestrian id (0 = scenery),
    `seed` a per-object integer that textures hash (lit windows).
    """

    shape: Shape
    center: FloatArray
    rotation: FloatArray
    half_size: FloatArray
    material: Material
    color: FloatArray
    secondary: FloatArray
    object_id: int = 0
    seed: int = 0

    def corners(self) -> FloatArray:
        """(8, 3) world corners of the primitive's oriented bounding box."""
        local = _UNIT_CUBE_CORNERS * self.half_size
        return np.asarray(local @ self.rotation.T + self.center, np.float64)

    def bounding_radius(self) -> float:
        """Radius of a sphere about `center` that contains the primitive."""
        if self.shape == Shape.ELLIPSOID:
            return float(np.max(self.half_size))
        if self.shape == Shape.CYLINDER:
            return float(np.hypot(self.half_size[0], self.half_size[2]))
        return float(np.linalg.norm(self.half_size))

    def to_local(self, points: FloatArray) -> FloatArray:
        """(N, 3) world points in the primitive's local frame."""
        return (points - self.center) @ self.rotation

    def normals_world(self, local_points: FloatArray) -> FloatArray:
        """(N, 3) unit outward normals (world) at surface points given in the local frame."""
        return local_normals(self, local_points) @ self.rotation.T


def make_primitive(
    shape: Shape,
    center: FloatArray,
    half_size: FloatArray,
    material: Material,
    color: FloatArray,
    *,
    rotation: FloatArray | None = None,
    secondary: FloatArray | None = None,
    object_id: int = 0,
    seed: int = 0,
) -> Primitive:
    """A primitive with float arrays and defaults (identity rotation, black secondary)."""
    return Primitive(
        shape=shape,
        center=np.asarray(center, dtype=np.float64),
        rotation=np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64),
        half_size=np.asarray(half_size, dtype=np.float64),
        material=material,
        color=np.asarray(color, dtype=np.float64),
        secondary=np.zeros(3) if secondary is None else np.asarray(secondary, dtype=np.float64),
        object_id=object_id,
        seed=seed,
    )


def rotation_z(yaw: float) -> FloatArray:
    """(3, 3) rotation about the z axis by `yaw` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_y(pitch: float) -> FloatArray:
    """(3, 3) rotation about the y axis by `pitch` radians."""
    c, s = np.cos(pitch), np.sin(pitch)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_x(roll: float) -> FloatArray:
    """(3, 3) rotation about the x axis by `roll` radians."""
    c, s = np.cos(roll), np.sin(roll)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def intersect(prim: Primitive, origin: FloatArray, dirs: FloatArray) -> FloatArray:
    """(N,) ray parameter of the first hit of rays `origin + t * dirs` with `prim`, inf if none."""
    o = (origin - prim.center) @ prim.rotation
    d = dirs @ prim.rotation
    if prim.shape == Shape.BOX:
        return _intersect_box(o, d, prim.half_size)
    if prim.shape == Shape.ELLIPSOID:
        return _intersect_ellipsoid(o, d, prim.half_size)
    return _intersect_cylinder(o, d, prim.half_size[0], prim.half_size[2])


def _intersect_box(o: FloatArray, d: FloatArray, half: FloatArray) -> FloatArray:
    """Slab test against the box |x_i| <= half_i for a common local origin `o` (3,)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (-half - o) * inv
        t2 = (half - o) * inv
    lo = np.fmin(t1, t2)  # fmin/fmax skip the NaN of 0 * inf (a ray on a slab's plane)
    hi = np.fmax(t1, t2)
    t_near = np.fmax(np.fmax(lo[:, 0], lo[:, 1]), lo[:, 2])
    t_far = np.fmin(np.fmin(hi[:, 0], hi[:, 1]), hi[:, 2])
    hit = (t_near <= t_far) & (t_near > MIN_HIT_T)
    return np.where(hit, t_near, np.inf)


def _intersect_ellipsoid(o: FloatArray, d: FloatArray, semi: FloatArray) -> FloatArray:
    """First root of |(o + t d) / semi| = 1 (scaling the space keeps t)."""
    os_ = o / semi
    ds = d / semi
    a = np.einsum("ij,ij->i", ds, ds)
    b = 2.0 * ds @ os_
    c = float(os_ @ os_) - 1.0
    disc = b * b - 4.0 * a * c
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(disc)) / (2.0 * a)
    return np.where((disc >= 0.0) & (t > MIN_HIT_T), t, np.inf)


def _intersect_cylinder(o: FloatArray, d: FloatArray, radius: float, half_h: float) -> FloatArray:
    """First hit with the side or the caps of the cylinder x^2 + y^2 <= r^2, |z| <= h."""
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    a = dx * dx + dy * dy
    b = 2.0 * (o[0] * dx + o[1] * dy)
    c = o[0] * o[0] + o[1] * o[1] - radius * radius
    disc = b * b - 4.0 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(disc)) / (2.0 * a)
        z_side = o[2] + t_side * dz
        side_ok = (disc >= 0.0) & (a > 0.0) & (t_side > MIN_HIT_T) & (np.abs(z_side) <= half_h)
        t_best = np.where(side_ok, t_side, np.inf)
        for cap_z in (-half_h, half_h):
            t_cap = (cap_z - o[2]) / dz
            px = o[0] + t_cap * dx
            py = o[1] + t_cap * dy
            cap_ok = (t_cap > MIN_HIT_T) & (px * px + py * py <= radius * radius)
            t_best = np.where(cap_ok & (t_cap < t_best), t_cap, t_best)
    return t_best


def local_normals(prim: Primitive, p: FloatArray) -> FloatArray:
    """(N, 3) unit outward normals in the local frame at local surface points `p` (N, 3)."""
    if prim.shape == Shape.ELLIPSOID:
        n = p / (prim.half_size**2)
    elif prim.shape == Shape.BOX:
        ratio = np.abs(p) / prim.half_size
        axis = np.argmax(ratio, axis=1)
        n = np.zeros_like(p)
        rows = np.arange(len(p))
        n[rows, axis] = np.sign(p[rows, axis])
    else:
        radius, half_h = prim.half_size[0], prim.half_size[2]
        on_cap = np.abs(p[:, 2]) >= half_h * (1.0 - 1e-6) - 1e-9
        side = np.stack([p[:, 0] / radius, p[:, 1] / radius, np.zeros(len(p))], axis=1)
        cap = np.stack([np.zeros(len(p)), np.zeros(len(p)), np.sign(p[:, 2])], axis=1)
        n = np.where(on_cap[:, None], cap, side)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    unit: FloatArray = n / np.maximum(norm, 1e-12)
    return unit


def ellipsoid_matrix(prim: Primitive) -> FloatArray:
    """(3, 3) M with the ellipsoid = {x : (x - c)^T M^-1 (x - c) <= 1}; M = R diag(a^2) R^T."""
    return (prim.rotation * prim.half_size**2) @ prim.rotation.T
