"""One constant-velocity Kalman filter per pedestrian (filterpy), fed by three sensors.

State (8,): x = [cx, cy, w, h, vcx, vcy, vw, vh] -- box centre, width and height in pixels
and their rates in pixels per second. Why this parametrisation, not SORT's [cx, cy, s, r]
(area, constant aspect) or ByteTrack's [cx, cy, a, h]:

- every observation is linear in it: a box xyxy is a linear map of (cx, cy, w, h), so a box
  observation is H_box = [I4 | 0], and an optical-flow velocity of the box centre is exactly
  (vcx, vcy), H_flow = [0 | I2 0]. Area or aspect would make flow and box models nonlinear
  or couple them through the size;
- a walking pedestrian's width breathes with the gait while the height stays put; separate
  w and h (each with its own rate) let the width change without dragging the height along,
  which a constant aspect r (SORT) cannot;
- all noises are proportional to the box height h (as ByteTrack / BoT-SORT): a pedestrian
  at 5 m and one at 40 m have the same *relative* uncertainty, so one set of constants
  serves every range and image size.

Time: `predict(dt_s)` takes the seconds since the last frame (from the stamps, frames may be
irregular or dropped). F(dt) = [[I, dt I], [0, I]]; Q(dt) is the discrete continuous-white-
noise-acceleration model per axis, q [[dt^3/3, dt^2/2], [dt^2/2, dt]] with q = (walk * h)^2,
so the uncertainty a track accumulates depends on the time it coasts, not on the frame rate.

Observation models, each with its own R (stds as fractions of the box height):
RGB box (position, `rgb_box_std_h`), depth box (position, larger: `depth_box_std_h`, the
LiDAR depth image is sparse and its boxes loose), optical flow (velocity of the box centre in
px/s, `flow_std_h_per_s`). In one frame several observations update the same filter one after
the other (sequential updates; their noises are independent, so the order does not change the
posterior).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from filterpy.kalman import KalmanFilter  # type: ignore[import-untyped]

from mcaptools.types import BoxSource, FloatArray

STATE_DIM = 8
BOX_DIM = 4
FLOW_DIM = 2

H_BOX: FloatArray = np.hstack([np.eye(BOX_DIM), np.zeros((BOX_DIM, BOX_DIM))])
"""Box observation: (cx, cy, w, h) of the state."""

H_FLOW: FloatArray = np.zeros((FLOW_DIM, STATE_DIM))
H_FLOW[0, 4] = H_FLOW[1, 5] = 1.0
"""Optical-flow observation: (vcx, vcy) of the state."""
CHI2_2DOF_999 = 13.8155
"""The chi-square quantile 0.999 of 2 degrees of freedom (a flow velocity's gate)."""


@dataclass(frozen=True)
class KalmanConfig:
    """Every noise of the box filter. Stds are fractions of the box height h (so they hold at
    any range and image size); rates are per second (so they hold at any frame rate)."""

    rgb_box_std_h: float = 0.05
    """Std of each of cx, cy, w, h of an RGB detector box (ByteTrack's 1/20 of h)."""
    depth_box_std_h: float = 0.15
    """Std of each of cx, cy, w, h of a depth (LiDAR) box: three times the RGB one, the depth
    image is sparse and its boxes cut at the ground and spill onto neighbours."""
    flow_std_h_per_s: float = 0.25
    """Std of each optical-flow velocity component, in box heights per second (limbs, and
    background features inside the box, spread the median motion)."""
    flow_std_min_px_s: float = 5.0
    """Floor of that std in px/s (a sub-pixel tracking error per frame at 10-30 Hz)."""
    flow_gate: float = CHI2_2DOF_999
    """Squared Mahalanobis distance of a flow velocity to the predicted one above which it is
    not used: a gross outlier (a box at the image's edge, features on what passes in front),
    which would turn the track around so that its next box no longer meets it, and a second
    track is born beside it. On the paper-table logs 1 of 76 flows by day and 4 of 66 at night
    lie past it (d2 up to 611: -373 px/s against +354 predicted); docs/history.md "Tracker rules
    as they came in": "The feet the LiDAR sees a frame later; optical flow gated". inf: every
    flow is used."""
    centre_walk_h: float = 1.0
    """Process noise of the centre: std of the velocity change over 1 s, in heights per second
    (sqrt of the white-acceleration spectral density over h). A pedestrian starts, stops or
    turns within about a second; a moving camera adds its own apparent motion."""
    size_walk_h: float = 0.3
    """Process noise of w and h: std of their rate's change over 1 s, in heights per second."""
    init_velocity_std_h_per_s: float = 1.0
    """Std of the unknown centre velocity of a new track (walking is ~0.8 h/s)."""
    init_size_rate_std_h_per_s: float = 0.3
    """Std of the unknown size rates of a new track."""
    min_height_px: float = 4.0
    """Floor of h in the noise scaling, so a degenerate box never gets zero noise."""

    def box_std_h(self, source: BoxSource) -> float:
        """The box-observation std (fraction of h) of a sensor: RGB or DEPTH."""
        if source == BoxSource.RGB:
            return self.rgb_box_std_h
        if source == BoxSource.DEPTH:
            return self.depth_box_std_h
        raise ValueError(f"no box observation model for source {BoxSource(source).name}")


def xyxy_to_z(xyxy: FloatArray) -> FloatArray:
    """(N, 4) [x_min, y_min, x_max, y_max] -> (N, 4) [cx, cy, w, h]."""
    b = np.asarray(xyxy, np.float64).reshape(-1, 4)
    wh = b[:, 2:] - b[:, :2]
    return np.hstack([b[:, :2] + wh / 2, wh])


def z_to_xyxy(z: FloatArray) -> FloatArray:
    """(N, 4) [cx, cy, w, h] -> (N, 4) [x_min, y_min, x_max, y_max]; negative sizes become 0."""
    c = np.asarray(z, np.float64).reshape(-1, 4)
    half = np.clip(c[:, 2:], 0.0, None) / 2
    return np.hstack([c[:, :2] - half, c[:, :2] + half])


@lru_cache(maxsize=8)
def transition(dt_s: float) -> FloatArray:
    """(8, 8) constant-velocity F(dt) (cached: every track of a frame shares its dt; do not
    modify the result)."""
    f = np.eye(STATE_DIM)
    f[:BOX_DIM, BOX_DIM:] = dt_s * np.eye(BOX_DIM)
    return f


@lru_cache(maxsize=8)
def _unit_process_noise(dt_s: float, config: KalmanConfig) -> FloatArray:
    walk = np.array([config.centre_walk_h] * 2 + [config.size_walk_h] * 2)
    q = walk**2
    out = np.zeros((STATE_DIM, STATE_DIM))
    idx = np.arange(BOX_DIM)
    out[idx, idx] = q * dt_s**3 / 3
    out[idx, idx + BOX_DIM] = out[idx + BOX_DIM, idx] = q * dt_s**2 / 2
    out[idx + BOX_DIM, idx + BOX_DIM] = q * dt_s
    return out


def process_noise(dt_s: float, height_px: float, config: KalmanConfig) -> FloatArray:
    """(8, 8) Q(dt): continuous white-noise acceleration per axis, density (walk * h)^2."""
    return _unit_process_noise(dt_s, config) * height_px**2


class BoxFilter:
    """The filter of one track: a filterpy `KalmanFilter` over the state in the module
    docstring, with one method per observation model."""

    def __init__(self, kf: KalmanFilter, config: KalmanConfig) -> None:
        self.kf = kf
        self.config = config

    @property
    def height_px(self) -> float:
        """The state's box height, floored at `min_height_px` (for noise scaling)."""
        return max(float(self.kf.x[3, 0]), self.config.min_height_px)

    def box(self) -> FloatArray:
        """(4,) xyxy of the current state (prior after `predict`, posterior after updates)."""
        cx, cy, w, h = self.kf.x[:BOX_DIM, 0]
        half_w, half_h = max(w, 0.0) / 2, max(h, 0.0) / 2
        return np.array([cx - half_w, cy - half_h, cx + half_w, cy + half_h])

    def velocity_px_s(self) -> tuple[float, float]:
        """(vcx, vcy) of the box centre in px/s."""
        return float(self.kf.x[4, 0]), float(self.kf.x[5, 0])

    def predict(self, dt_s: float) -> None:
        """Advance the state by `dt_s` seconds (0: unchanged)."""
        if dt_s <= 0:
            return
        # A shrinking box must not predict through zero size: stop the size rates instead.
        x = self.kf.x[:, 0]
        for size in (2, 3):
            if x[size] + dt_s * x[size + BOX_DIM] <= self.config.min_height_px:
                x[size + BOX_DIM] = 0.0
        self.kf.predict(F=transition(dt_s), Q=process_noise(dt_s, self.height_px, self.config))

    def box_noise(self, source: BoxSource) -> FloatArray:
        """(4, 4) R of a box observation by `source` (RGB or DEPTH) at the current size."""
        std = self.config.box_std_h(source) * self.height_px
        return np.eye(BOX_DIM) * std**2

    def update_box(self, xyxy: FloatArray, source: BoxSource) -> None:
        """Correct the state with one box (4,) xyxy seen by `source` (RGB or DEPTH)."""
        x0, y0, x1, y1 = (float(v) for v in xyxy)
        z = np.array([[(x0 + x1) / 2], [(y0 + y1) / 2], [x1 - x0], [y1 - y0]])
        self.kf.update(z, R=self.box_noise(source), H=H_BOX)

    def update_flow(self, velocity_px_s: tuple[float, float]) -> bool:
        """Correct the state with an optical-flow velocity (vx, vy) of the box centre, px/s,
        unless it lies beyond `flow_gate` of the predicted velocity; whether it was used."""
        std = max(self.config.flow_std_h_per_s * self.height_px, self.config.flow_std_min_px_s)
        z = np.asarray(velocity_px_s, np.float64).reshape(FLOW_DIM, 1)
        r = np.eye(FLOW_DIM) * std**2
        if math.isfinite(self.config.flow_gate):
            residual = z - H_FLOW @ self.kf.x
            s = H_FLOW @ self.kf.P @ H_FLOW.T + r
            if (residual.T @ np.linalg.solve(s, residual)).item() > self.config.flow_gate:
                return False
        self.kf.update(z, R=r, H=H_FLOW)
        return True

    def box_distances(self, xyxy: FloatArray, source: BoxSource) -> FloatArray:
        """(M,) squared Mahalanobis distances of M boxes (M, 4) xyxy to the predicted box,
        under the observation model of `source`; chi-square with 4 degrees of freedom."""
        z = xyxy_to_z(xyxy)
        if not len(z):
            return np.zeros(0)
        residual = z - self.kf.x[:BOX_DIM, 0]
        s = self.kf.P[:BOX_DIM, :BOX_DIM] + self.box_noise(source)
        solved = np.linalg.solve(s, residual.T)
        d2: FloatArray = np.einsum("ij,ji->i", residual, solved)
        return d2


class BoxFilterFactory:
    """Gives every new track its own filter (norfair's factory pattern), from one config."""

    def __init__(self, config: KalmanConfig | None = None) -> None:
        self.config = config or KalmanConfig()

    def new(self, xyxy: FloatArray, source: BoxSource = BoxSource.RGB) -> BoxFilter:
        """A filter at box (4,) xyxy seen by `source`, with unknown (zero-mean) rates."""
        c = self.config
        kf = KalmanFilter(dim_x=STATE_DIM, dim_z=BOX_DIM)
        kf.x = np.zeros((STATE_DIM, 1))
        kf.x[:BOX_DIM, 0] = xyxy_to_z(xyxy)[0]
        kf.H = H_BOX.copy()
        h = max(float(kf.x[3, 0]), c.min_height_px)
        # Position as uncertain as the birth observation; the rates are unobserved yet, so
        # their std is that of a pedestrian's plausible speed.
        std = np.array(
            [c.box_std_h(source)] * 4
            + [c.init_velocity_std_h_per_s] * 2
            + [c.init_size_rate_std_h_per_s] * 2
        )
        kf.P = np.diag((std * h) ** 2)
        kf.R = np.eye(BOX_DIM) * (c.box_std_h(source) * h) ** 2
        return BoxFilter(kf, c)
