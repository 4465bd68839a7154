"""Dataset converters: folders of a public driving dataset -> an input-style MCAP drive log.

Each converter streams its frames through `mcaptools.io.logwriter.SensorLogWriter` (so the
log looks like what a robot records: images, scans, calibration, transforms, and ground truth
where the dataset has labels) and returns a `ConvertSummary`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mcaptools.types import FloatArray, Transform

NS_PER_S = 1_000_000_000
FRAME_PERIOD_NS = 100_000_000
"""10 Hz: the frame rate given to datasets that come without timestamps."""


@dataclass(frozen=True)
class ConvertSummary:
    """What a converter wrote: the layout it recognised, counts and the time span."""

    layout: str
    images: int
    scans: int
    pedestrians: int
    topics: tuple[str, ...]
    first_stamp_ns: int
    last_stamp_ns: int
    timestamps: str
    """Where the stamps came from: "timestamps.txt" or "10 Hz (no timestamps)"."""

    def __str__(self) -> str:
        span_s = (self.last_stamp_ns - self.first_stamp_ns) / NS_PER_S
        return (
            f"{self.layout}: {self.images} images, {self.scans} scans, "
            f"{self.pedestrians} pedestrian boxes, {span_s:.1f} s ({self.timestamps})"
        )


def rotation_to_quaternion(R: FloatArray) -> FloatArray:
    """Unit quaternion (x, y, z, w) of the rotation nearest to R (3, 3), w >= 0.

    Calibration files print rotations to 7 digits, so R is first made orthonormal (SVD).
    """
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64).reshape(3, 3))
    m = U @ Vt
    if np.linalg.det(m) < 0:
        raise ValueError(f"not a rotation (a reflection): {np.asarray(R).tolist()}")
    # Shepperd's method: pivot on the largest of w, x, y, z for stability.
    trace = float(np.trace(m))
    pivots = [trace, m[0, 0], m[1, 1], m[2, 2]]
    k = int(np.argmax(pivots))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    quat = np.array(q, dtype=np.float64)
    quat /= np.linalg.norm(quat)
    return -quat if quat[3] < 0 else quat


def transform_from_matrix(
    parent: str, child: str, child_to_parent: FloatArray, stamp_ns: int, static: bool
) -> Transform:
    """The `Transform` of a (4, 4) rigid matrix that maps `child` points into `parent`."""
    m = np.asarray(child_to_parent, dtype=np.float64).reshape(4, 4)
    return Transform(
        parent_frame=parent,
        child_frame=child,
        stamp_ns=stamp_ns,
        translation=m[:3, 3].copy(),
        rotation=rotation_to_quaternion(m[:3, :3]),
        static=static,
    )
