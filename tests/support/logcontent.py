"""Two MCAP logs compared by what they hold, not by their bytes.

Exactly, because it is the same on any machine: the header profile, schemas, channels (topic,
encoding, metadata), metadata records, attachments, and per message its topic, log and publish
time, sequence, and the decoded stamps, frame ids, sizes and counts; ground-truth boxes whole
(the simulator rounds them, see `mcaptools.sim.truth.TRUTH_DECIMALS`).
Within `Tolerance`, because another CPU's float rounding can reach them: decoded pixels, LiDAR
points and intensities, calibration matrices, transforms. A message whose bytes are equal is
never decoded.

`content_differences(a, b)` lists the differences as lines (empty: the same content).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader

from mcaptools.io.decode import Decoder, decoder_for
from mcaptools.types import BoxesMessage, CameraCalibration, CameraFrame, LidarScan, Transform

MAX_LINES = 40
"""Differences listed before the rest are only counted."""


@dataclass(frozen=True)
class Tolerance:
    """How far decoded values of the same content may lie apart.

    The defaults sit far above what last-bit rounding can do (1e-13 relative) and far below
    what a real change does: a moved pedestrian, another texture or light, another LiDAR mount.
    """

    pixel_levels: int = 2
    """A decoded 8-bit pixel value may differ by this many levels (a pixel of the render that
    rounds to its neighbour value spreads over its 8x8 JPEG block)..."""
    pixel_outlier_share: float = 1e-4
    """... and at most this share of an image's values by more."""
    point_m: float = 1.0 / 128.0
    """A LiDAR coordinate may differ by one quantum of the simulator's grid..."""
    point_outlier_share: float = 1e-4
    """... and this share of a scan's points by more (a ray that grazes an edge may hit what
    lies behind it instead)."""
    intensity: float = 1.0 / 255.0 + 1e-6
    """Intensities may differ by one of the simulator's 255 levels."""
    float_rel: float = 1e-9
    """Calibration and transform values: relative (and absolute, near zero) difference."""


def content_differences(a: Path, b: Path, tol: Tolerance | None = None) -> list[str]:
    """What differs between the logs `a` and `b`, one line per difference."""
    tol = tol or Tolerance()
    out: list[str] = []
    la, lb = _Log(a), _Log(b)
    _same(out, "profile", la.profile, lb.profile)
    _same(out, "schemas", la.schemas, lb.schemas)
    _same(out, "channels", la.channels, lb.channels)
    _same(out, "metadata", la.metadata, lb.metadata)
    _same(out, "attachments", la.attachments, lb.attachments)
    counts_a, counts_b = la.counts(), lb.counts()
    _same(out, "message counts", counts_a, counts_b)
    if counts_a != counts_b:
        return out
    for i, (ma, mb) in enumerate(zip(la.messages(), lb.messages(), strict=True)):
        where = f"message {i} ({ma.topic} at log time {ma.log_time} ns)"
        _same(out, f"{where}: record", ma.record, mb.record)
        if ma.data != mb.data:
            decoder = la.decoders[ma.topic]
            if decoder is None:
                out.append(f"{where}: bytes differ and this package does not decode them")
            else:
                out += [f"{where}: {d}" for d in _decoded_differences(decoder, ma, mb, tol)]
        if len(out) > MAX_LINES:
            return [*out[:MAX_LINES], "... and more"]
    return out


@dataclass(frozen=True)
class _Message:
    topic: str
    log_time: int
    record: tuple[int, int, int]
    """log time, publish time, sequence."""
    data: bytes


class _Log:
    def __init__(self, path: Path) -> None:
        self.path = path
        with path.open("rb") as f:
            reader = make_reader(f)
            header = reader.get_header()
            summary = reader.get_summary()
            assert summary is not None, f"{path} has no summary"
            self.profile = header.profile
            self.schemas = sorted(
                (s.name, s.encoding, bytes(s.data)) for s in summary.schemas.values()
            )
            self.channels = sorted(
                (
                    c.topic,
                    c.message_encoding,
                    sorted(c.metadata.items()),
                    summary.schemas[c.schema_id].name if c.schema_id else "",
                )
                for c in summary.channels.values()
            )
            self.metadata = sorted(
                (m.name, sorted(m.metadata.items())) for m in reader.iter_metadata()
            )
            self.attachments = sorted(
                (x.name, x.media_type, x.log_time, bytes(x.data)) for x in reader.iter_attachments()
            )
            self.decoders: dict[str, Decoder | None] = {}
            for c in summary.channels.values():
                s = summary.schemas.get(c.schema_id)
                self.decoders[c.topic] = (
                    decoder_for(c.message_encoding, s.name, s.encoding, bytes(s.data))
                    if s is not None
                    else None
                )

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for m in self.messages():
            out[m.topic] = out.get(m.topic, 0) + 1
        return out

    def messages(self) -> Iterator[_Message]:
        with self.path.open("rb") as f:
            for _, channel, m in make_reader(f).iter_messages(log_time_order=True):
                yield _Message(
                    channel.topic,
                    m.log_time,
                    (m.log_time, m.publish_time, m.sequence),
                    bytes(m.data),
                )


def _same(out: list[str], what: str, a: Any, b: Any) -> None:
    if a != b:
        out.append(f"{what} differ: {_short(a)} vs {_short(b)}")


def _short(value: Any, limit: int = 300) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def _decoded_differences(decoder: Decoder, a: _Message, b: _Message, tol: Tolerance) -> list[str]:
    va = decoder.decode(a.data, a.topic, a.log_time)
    vb = decoder.decode(b.data, b.topic, b.log_time)
    if type(va) is not type(vb):
        return [f"decodes to {type(va).__name__} vs {type(vb).__name__}"]
    if isinstance(va, CameraFrame) and isinstance(vb, CameraFrame):
        return _frame_differences(va, vb, tol)
    if isinstance(va, LidarScan) and isinstance(vb, LidarScan):
        return _scan_differences(va, vb, tol)
    if isinstance(va, CameraCalibration) and isinstance(vb, CameraCalibration):
        out = _exact(va, vb, ("frame_id", "width", "height", "distortion_model"))
        return out + _close(va, vb, ("K", "P", "R", "D"), tol.float_rel)
    if isinstance(va, BoxesMessage) and isinstance(vb, BoxesMessage):
        return _boxes_differences(va, vb)
    if isinstance(va, list) and isinstance(vb, list):
        return _transforms_differences(va, vb, tol)
    return [f"no comparison for {type(va).__name__}"]


def _exact(a: Any, b: Any, names: tuple[str, ...]) -> list[str]:
    return [
        f"{n}: {_short(getattr(a, n))} vs {_short(getattr(b, n))}"
        for n in names
        if getattr(a, n) != getattr(b, n)
    ]


def _close(a: Any, b: Any, names: tuple[str, ...], rel: float) -> list[str]:
    out = []
    for n in names:
        x, y = np.asarray(getattr(a, n), np.float64), np.asarray(getattr(b, n), np.float64)
        if x.shape != y.shape or not np.allclose(x, y, rtol=rel, atol=rel):
            out.append(f"{n}: {_short(x.tolist())} vs {_short(y.tolist())}")
    return out


def _frame_differences(a: CameraFrame, b: CameraFrame, tol: Tolerance) -> list[str]:
    out = _exact(a, b, ("frame_id", "stamp_ns"))
    if a.rgb.shape != b.rgb.shape:
        return [*out, f"image size {a.rgb.shape} vs {b.rgb.shape}"]
    diff = np.abs(a.rgb.astype(np.int16) - b.rgb.astype(np.int16))
    share = float(np.count_nonzero(diff > tol.pixel_levels)) / diff.size
    if share > tol.pixel_outlier_share:
        out.append(
            f"{share:.2%} of pixel values differ by more than {tol.pixel_levels} levels "
            f"(at most {tol.pixel_outlier_share:.2%} may; largest {int(diff.max())})"
        )
    return out


def _scan_differences(a: LidarScan, b: LidarScan, tol: Tolerance) -> list[str]:
    out = _exact(a, b, ("frame_id", "stamp_ns"))
    if a.points.shape != b.points.shape:
        return [*out, f"{len(a.points)} points vs {len(b.points)}"]
    far = np.abs(a.points.astype(np.float64) - b.points.astype(np.float64)).max(axis=1)
    share = float(np.count_nonzero(far > tol.point_m)) / max(len(far), 1)
    if share > tol.point_outlier_share:
        out.append(
            f"{share:.2%} of points lie more than {tol.point_m:.4f} m from their counterpart "
            f"(at most {tol.point_outlier_share:.2%} may; farthest {float(far.max()):.3f} m)"
        )
    if (a.intensity is None) != (b.intensity is None):
        out.append("one scan has intensities, the other not")
    elif a.intensity is not None and b.intensity is not None:
        worst = float(np.abs(a.intensity - b.intensity).max(initial=0.0))
        if worst > tol.intensity:
            out.append(f"intensities differ by up to {worst:.4f} (at most {tol.intensity:.4f})")
    return out


def _boxes_differences(a: BoxesMessage, b: BoxesMessage) -> list[str]:
    out = _exact(a, b, ("frame_id", "stamp_ns"))
    for name in ("xyxy", "score", "track_id", "source", "range_m", "visibility"):
        x, y = getattr(a.boxes, name), getattr(b.boxes, name)
        if x.shape != y.shape or not np.array_equal(x, y):
            out.append(f"boxes {name}: {_short(x.tolist())} vs {_short(y.tolist())}")
    return out


def _transforms_differences(a: list[Transform], b: list[Transform], tol: Tolerance) -> list[str]:
    if len(a) != len(b):
        return [f"{len(a)} transforms vs {len(b)}"]
    out = []
    for ta, tb in zip(a, b, strict=True):
        out += _exact(ta, tb, ("parent_frame", "child_frame", "stamp_ns", "static"))
        out += _close(ta, tb, ("translation", "rotation"), tol.float_rel)
    return out
