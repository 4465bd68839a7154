"""The front camera: a pinhole model and a z-buffer renderer over the analytic primitives.

Every pixel centre casts a ray (camera optical frame: x right, y down, z forward; directions
scaled to z = 1 so the ray parameter is the z-depth). The ground plane fills the z-buffer first;
each primitive then casts only the rays inside its projected bounding rectangle and keeps the
nearer hits. Pedestrians are rendered into their own patch first (nearest of their parts), so
the renderer knows how many pixels each pedestrian covers unoccluded as well as how many stay
visible in the final image: the truth's visibility is their ratio.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from mcaptools.sim.geometry import Primitive, intersect, local_normals
from mcaptools.sim.lighting import LightingModel, Surfaces, shade
from mcaptools.sim.materials import albedo, emission
from mcaptools.types import CameraCalibration, FloatArray, IntArray, UInt8Array

#: Index-buffer values of pixels that show the ground and the sky.
GROUND_INDEX = -1
SKY_INDEX = -2

# Optical frame axes expressed in base_link (x forward, y left, z up): columns are x_cam
# (right = -y), y_cam (down = -z) and z_cam (forward = +x).
_BASE_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
_BOX_EDGES = [(i, i ^ bit) for i in range(8) for bit in (1, 2, 4) if i < i ^ bit]

GroundAlbedo = Callable[[FloatArray, FloatArray], FloatArray]


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera on the ego: image size, horizontal field of view, mount on base_link.

    `mount_m` is the optical centre in base_link; `pitch_deg` tilts it down. The intrinsics put
    the principal point at the image centre, with square pixels.

    The defaults are KITTI's colour camera (cam 2, rectified): 1242x375 px, 81.4 degrees of
    horizontal field of view (f = 721.5 px there, 722 px here), 1.65 m above the road.
    """

    width: int = 1242
    height: int = 375
    hfov_deg: float = 81.4
    mount_m: tuple[float, float, float] = (1.6, 0.0, 1.65)
    pitch_deg: float = 0.0
    near_m: float = 0.1
    far_m: float = 300.0

    def intrinsics(self) -> FloatArray:
        """(3, 3) K."""
        f = (self.width / 2.0) / np.tan(np.radians(self.hfov_deg) / 2.0)
        return np.array(
            [[f, 0.0, (self.width - 1) / 2.0], [0.0, f, (self.height - 1) / 2.0], [0, 0, 1.0]]
        )

    def calibration(self, frame_id: str) -> CameraCalibration:
        """The calibration a camera_info topic carries (rectified: P = [K | 0], R = I, no D)."""
        K = self.intrinsics()
        return CameraCalibration(
            frame_id=frame_id,
            width=self.width,
            height=self.height,
            K=K,
            P=np.hstack([K, np.zeros((3, 1))]),
            R=np.eye(3),
            D=np.zeros(5),
            distortion_model="plumb_bob",
        )

    def base_from_camera(self) -> FloatArray:
        """(4, 4) transform of optical-frame points into base_link."""
        pitch = np.radians(self.pitch_deg)
        c, s = np.cos(pitch), np.sin(pitch)
        tilt = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # nose down for pitch > 0
        m = np.eye(4)
        m[:3, :3] = tilt @ _BASE_FROM_OPTICAL
        m[:3, 3] = self.mount_m
        return m

    def pixel_rays(self) -> FloatArray:
        """(H, W, 3) ray directions through pixel centres in the optical frame, z = 1."""
        K = self.intrinsics()
        u = (np.arange(self.width) - K[0, 2]) / K[0, 0]
        v = (np.arange(self.height) - K[1, 2]) / K[1, 1]
        rays = np.ones((self.height, self.width, 3))
        rays[:, :, 0] = u[None, :]
        rays[:, :, 1] = v[:, None]
        return rays


@dataclass(frozen=True)
class RenderResult:
    """A rendered frame: `rgb` (H, W, 3) uint8, `depth` (H, W) z-depth in metres (inf = sky),
    `object_id` (H, W) the pedestrian id seen at each pixel (0 = not a pedestrian),
    `primitive` (H, W) the index of the primitive seen (GROUND_INDEX, SKY_INDEX),
    `own_pixels` pixels each pedestrian covers in the image if nothing else were there."""

    rgb: UInt8Array
    depth: FloatArray
    object_id: IntArray
    primitive: npt.NDArray[np.int32]
    own_pixels: dict[int, int] = field(default_factory=dict)

    def visible_pixels(self, ped_id: int) -> int:
        """Pixels that show pedestrian `ped_id` in the final image."""
        return int(np.count_nonzero(self.object_id == ped_id))


@dataclass
class _Buffers:
    depth: FloatArray
    index: npt.NDArray[np.int32]
    own_pixels: dict[int, int]


def render(
    camera: CameraModel,
    world_from_camera: FloatArray,
    primitives: Sequence[Primitive],
    ground: GroundAlbedo,
    lighting: LightingModel,
    world_from_base: FloatArray,
    rng: np.random.Generator,
) -> RenderResult:
    """Render `primitives` over the ground plane as seen from `world_from_camera` (4, 4)."""
    rays_cam = camera.pixel_rays()
    rot = world_from_camera[:3, :3]
    origin = world_from_camera[:3, 3]
    rays = rays_cam @ rot.T
    buf = _ground_buffers(rays, origin, camera.far_m)
    for group in _visible_groups(camera, world_from_camera, primitives):
        _draw_group(buf, group, primitives, camera, world_from_camera, rays)
    index = buf.index
    surfaces = _surfaces(buf, rays, origin, primitives, ground, lighting)
    rgb = shade(lighting, surfaces, index != SKY_INDEX, rays, origin, world_from_base, rng)
    ped_of_index = np.array([p.object_id for p in primitives] + [0, 0], dtype=np.int64)
    return RenderResult(
        rgb=rgb,
        depth=np.where(index == SKY_INDEX, np.inf, buf.depth),
        object_id=ped_of_index[index],
        primitive=index,
        own_pixels=buf.own_pixels,
    )


def _ground_buffers(rays: FloatArray, origin: FloatArray, far_m: float) -> _Buffers:
    """Depth and index buffers holding the ground plane z = 0 (and sky where it is not)."""
    dz = rays[:, :, 2]
    with np.errstate(divide="ignore"):
        t = np.where(dz < 0.0, -origin[2] / dz, np.inf)
    ground = t < far_m
    depth = np.where(ground, t, np.inf)
    index = np.where(ground, GROUND_INDEX, SKY_INDEX).astype(np.int32)
    return _Buffers(depth, index, {})


def projected_extent(
    corners_cam: FloatArray, camera: CameraModel
) -> tuple[float, float, float, float] | None:
    """(u_min, u_max, v_min, v_max) of the projection of the convex hull of box corners (8, 3)
    given in the optical frame, clipped at the near plane; None when all of it is behind."""
    z = corners_cam[:, 2]
    near = camera.near_m
    pts = [corners_cam[z >= near]]
    for a, b in _BOX_EDGES:
        if (z[a] - near) * (z[b] - near) < 0.0:
            w = (near - z[a]) / (z[b] - z[a])
            pts.append((corners_cam[a] + w * (corners_cam[b] - corners_cam[a]))[None, :])
    front = np.concatenate(pts)
    if len(front) == 0:
        return None
    K = camera.intrinsics()
    u = K[0, 0] * front[:, 0] / front[:, 2] + K[0, 2]
    v = K[1, 1] * front[:, 1] / front[:, 2] + K[1, 2]
    return float(u.min()), float(u.max()), float(v.min()), float(v.max())


def screen_rect(
    prim: Primitive, camera: CameraModel, world_from_camera: FloatArray
) -> tuple[int, int, int, int] | None:
    """(row0, row1, col0, col1), end-exclusive, of the pixels whose rays may hit `prim`."""
    rot, origin = world_from_camera[:3, :3], world_from_camera[:3, 3]
    extent = projected_extent((prim.corners() - origin) @ rot, camera)
    if extent is None:
        return None
    u0, u1, v0, v1 = extent
    c0 = max(int(np.floor(u0)), 0)
    c1 = min(int(np.ceil(u1)) + 1, camera.width)
    r0 = max(int(np.floor(v0)), 0)
    r1 = min(int(np.ceil(v1)) + 1, camera.height)
    if c0 >= c1 or r0 >= r1:
        return None
    return r0, r1, c0, c1


def _visible_groups(
    camera: CameraModel, world_from_camera: FloatArray, primitives: Sequence[Primitive]
) -> list[list[int]]:
    """Indices of primitives that may be in view, grouped by pedestrian (scenery one by one)."""
    centres = np.array([p.center for p in primitives])
    radii = np.array([p.bounding_radius() for p in primitives])
    cam = (centres - world_from_camera[:3, 3]) @ world_from_camera[:3, :3]
    K = camera.intrinsics()
    keep = (cam[:, 2] + radii > camera.near_m) & (cam[:, 2] - radii < camera.far_m)
    for axis, size in ((0, camera.width), (1, camera.height)):
        f, c = K[axis, axis], K[axis, 2]
        for edge in (-0.5, size - 0.5):
            slope = (edge - c) / f
            sign = -1.0 if edge > 0 else 1.0
            normal = np.array([sign, -sign * slope]) / np.hypot(1.0, slope)
            dist = normal[0] * cam[:, axis] + normal[1] * cam[:, 2]
            keep &= dist > -radii
    groups: dict[int, list[int]] = {}
    singles: list[list[int]] = []
    for i in (int(k) for k in np.flatnonzero(keep)):
        oid = primitives[i].object_id
        if oid > 0:
            groups.setdefault(oid, []).append(int(i))
        else:
            singles.append([int(i)])
    return singles + [groups[k] for k in sorted(groups)]


def _draw_group(
    buf: _Buffers,
    group: list[int],
    primitives: Sequence[Primitive],
    camera: CameraModel,
    world_from_camera: FloatArray,
    rays: FloatArray,
) -> None:
    """Z-buffer one object (a pedestrian's parts together) into the buffers."""
    rects = {i: screen_rect(primitives[i], camera, world_from_camera) for i in group}
    live = {i: r for i, r in rects.items() if r is not None}
    if not live:
        return
    r0 = min(r[0] for r in live.values())
    r1 = max(r[1] for r in live.values())
    c0 = min(r[2] for r in live.values())
    c1 = max(r[3] for r in live.values())
    depth = np.full((r1 - r0, c1 - c0), np.inf)
    index = np.full((r1 - r0, c1 - c0), SKY_INDEX, dtype=np.int32)
    origin = world_from_camera[:3, 3]
    for i, (a0, a1, b0, b1) in live.items():
        d = rays[a0:a1, b0:b1].reshape(-1, 3)
        t = intersect(primitives[i], origin, d).reshape(a1 - a0, b1 - b0)
        sub = depth[a0 - r0 : a1 - r0, b0 - c0 : b1 - c0]
        sub_index = index[a0 - r0 : a1 - r0, b0 - c0 : b1 - c0]
        nearer = t < sub
        sub[nearer] = t[nearer]
        sub_index[nearer] = i
    oid = primitives[group[0]].object_id
    if oid > 0:
        buf.own_pixels[oid] = int(np.count_nonzero(np.isfinite(depth)))
    target = buf.depth[r0:r1, c0:c1]
    target_index = buf.index[r0:r1, c0:c1]
    nearer = depth < target
    target[nearer] = depth[nearer]
    target_index[nearer] = index[nearer]


def _surfaces(
    buf: _Buffers,
    rays: FloatArray,
    origin: FloatArray,
    primitives: Sequence[Primitive],
    ground: GroundAlbedo,
    lighting: LightingModel,
) -> Surfaces:
    """Per pixel (H, W, 3): albedo, emitted light, world normal and world point."""
    h, w = buf.index.shape
    index = buf.index.reshape(-1)
    flat_rays = rays.reshape(-1, 3)
    depth = np.where(np.isfinite(buf.depth), buf.depth, 0.0).reshape(-1)
    points = origin + depth[:, None] * flat_rays
    colour = np.zeros((h * w, 3))
    glow = np.zeros((h * w, 3))
    normals = np.zeros((h * w, 3))
    normals[:, 2] = 1.0
    on_ground = index == GROUND_INDEX
    colour[on_ground] = ground(points[on_ground, 0], points[on_ground, 1])
    order = np.argsort(index, kind="stable")
    values, starts = np.unique(index[order], return_index=True)
    ends = np.append(starts[1:], len(order))
    for value, s, e in zip(values, starts, ends, strict=True):
        if value < 0:
            continue
        pix = order[s:e]
        prim = primitives[int(value)]
        p_local = prim.to_local(points[pix])
        n_local = local_normals(prim, p_local)
        normals[pix] = n_local @ prim.rotation.T
        glow[pix] = emission(prim, p_local, n_local, lighting.lit_windows)
        colour[pix] = albedo(prim, p_local, n_local)
    shape = (h, w, 3)
    return Surfaces(
        colour.reshape(shape), glow.reshape(shape), normals.reshape(shape), points.reshape(shape)
    )
