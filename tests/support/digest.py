"""What ped-annotate wrote, as plain numbers for golden files, and their comparisons.

Images become moments per block (`BLOCKS`: each image cut into equal blocks): a block's pixels
with a value, the sums of their columns and of their rows, and of their values: a depth image
(32FC1) the sum of its depths in millimetres, a colour image (rgb8) the sum of each channel.
Positions and colours are compared exactly, depth sums within a bound derived from the
per-pixel rounding (`depth_bound_mm`), so another CPU's rounding passes and a real change
fails (tests/test_golden_comparisons.py proves both):

- A pixel's position and its colour are the same on any CPU: mcaptools.depth computes cells,
  pixels and grey levels in float64 and rounds once, and CPUs' float64 kernels differ by
  ~1e-16, far less than any cell edge or level is near (a colour can change only where its
  depth can, `colour_bound`).
- A pixel's depth is a float64 result rounded once to float32, so two CPUs' values differ by
  at most one float32 step (`np.spacing`: 1.9e-3 mm at 20 m). A block's depth sum may then
  differ by the sum of those steps over its pixels (plus the golden file's 1e-3 mm of
  rounding); with 4 x 8 blocks that bound stays under a millimetre on the sample logs, so a
  lost point, a one-pixel shift or one depth 1 cm off moves a block beyond it.
- A colour pixel changes only if its depth, moved by one float32 step, crosses a grey level
  boundary, and then by at most the palette's largest step per channel: the bound of a
  block's channel sums is that step times the number of such pixels (0 on the sample logs).

Boxes keep their coordinates, score, source, track id and range, compared within
`BoxTolerance`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders
from scipy.optimize import linear_sum_assignment  # type: ignore[import-untyped]

from mcaptools.depth import depth_to_grey, depth_to_jet
from mcaptools.io.decode import plain_image
from mcaptools.io.read import LogReader, RawMessage
from mcaptools.io.ros2msg import MARKER_CUBE, MARKER_TEXT
from mcaptools.types import BoxesMessage

IMAGE_SUFFIXES = ("/depth", "/range_image", "/depth_color")
COLOUR_SUFFIX = "/depth_color"
DECIMALS = 4
"""Decimal places kept in golden files (pixels, scores, metres): far finer than the
tolerances, so the file shows what moved."""
BLOCKS = (4, 8)
"""Rows and columns of equal blocks each image's moments are taken over: enough that a
block's depth bound (the sum of its pixels' float32 steps) stays far below 1 cm."""
SUM_DECIMALS = 3
"""Decimal places of a block's depth sum in millimetres (the golden file's rounding)."""
SUM_ROUNDING_MM = 10.0**-SUM_DECIMALS
"""What that rounding may add to a difference of two sums (half a unit each side); bounds
are rounded up."""


@dataclass
class LogImages:
    """The new image channels of an output, decoded: per topic, (log_time, image) in log
    order, depth images (H, W) float32 metres, colour images (H, W, 3) uint8; and the run's
    depth_max_range_m (the far end of the colour scale)."""

    images: dict[str, list[tuple[int, np.ndarray]]]
    counts: dict[str, int]
    max_range_m: float


def read_images(path: Path) -> LogImages:
    """Every message count of `path`, and its new image channels decoded."""
    images: dict[str, list[tuple[int, np.ndarray]]] = {}
    counts: dict[str, int] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        run = {m.name: dict(m.metadata) for m in reader.iter_metadata()}["ped-annotate"]
        for _, channel, message in reader.iter_messages(log_time_order=True):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic.endswith(IMAGE_SUFFIXES):
                img = plain_image(channel.message_encoding, message.data)
                array = img.depth() if img.depth() is not None else img.rgb()
                assert array is not None, f"{img.encoding} image of {img.width}x{img.height}"
                images.setdefault(channel.topic, []).append((message.log_time, array))
    max_range_m = float(json.loads(run["config"])["depth_max_range_m"])
    return LogImages(images, counts, max_range_m)


def image_moments(path: Path) -> dict[str, Any]:
    """Per topic the message count; per new image channel a row per image (`moments_of`)."""
    return moments_of(read_images(path))


def moments_of(log: LogImages) -> dict[str, Any]:
    """{"counts": per topic, "images": per image topic a list, per image, of [log_time, width,
    height, blocks]}: blocks row by row, each [pixels with a value, depth sum in mm, its bound,
    column sum, row sum] for a depth image, [pixels, red, green, blue sums, their bound, column
    sum, row sum] for a colour image."""
    out: dict[str, Any] = {"counts": dict(log.counts), "images": {}}
    for topic, rows in log.images.items():
        # a colour image's depth twin: C/depth beside C/depth_color, at the same log time
        depth_of = dict(log.images.get(topic.removesuffix(COLOUR_SUFFIX) + "/depth", []))
        for log_time, array in rows:
            h, w = array.shape[:2]
            if array.ndim == 2:
                blocks = _depth_blocks(array)
            else:
                blocks = _colour_blocks(array, depth_of.get(log_time), log.max_range_m)
            out["images"].setdefault(topic, []).append([log_time, w, h, blocks])
    return out


def _block_slices(h: int, w: int) -> list[tuple[slice, slice]]:
    r_edges = np.linspace(0, h, BLOCKS[0] + 1).round().astype(int)
    c_edges = np.linspace(0, w, BLOCKS[1] + 1).round().astype(int)
    return [
        (slice(r_edges[i], r_edges[i + 1]), slice(c_edges[j], c_edges[j + 1]))
        for i in range(BLOCKS[0])
        for j in range(BLOCKS[1])
    ]


def depth_bound_mm(depth: np.ndarray) -> float:
    """How far another CPU may move the sum, in mm, of these float32 depths: one float32
    step of each (the module docstring says why)."""
    return float(np.spacing(np.abs(depth.astype(np.float32))).astype(np.float64).sum() * 1000)


def _depth_blocks(depth: np.ndarray) -> list[list[Any]]:
    out = []
    for rs, cs in _block_slices(*depth.shape):
        rows, cols = np.nonzero(depth[rs, cs] > 0)
        d = depth[rs, cs][rows, cols]
        total = math.fsum(d.astype(np.float64).tolist()) * 1000
        out.append(
            [
                len(rows),
                round(total, SUM_DECIMALS),
                math.ceil(depth_bound_mm(d) * 10**SUM_DECIMALS) / 10**SUM_DECIMALS,  # up
                int((cols + cs.start).sum()),
                int((rows + rs.start).sum()),
            ]
        )
    return out


def colour_bound(depth: np.ndarray, max_range_m: float) -> np.ndarray:
    """(H, W) bool: the pixels whose colour another CPU may change, those whose depth moved
    by one float32 step crosses a grey level boundary."""
    d = depth.astype(np.float32)
    up, down = np.nextafter(d, np.float32(np.inf)), np.nextafter(d, np.float32(0))
    grey = depth_to_grey(d, max_range_m)
    moved = (depth_to_grey(up, max_range_m) != grey) | (depth_to_grey(down, max_range_m) != grey)
    return moved & (d > 0)  # an empty pixel stays empty: its 0 is written, not computed


def _palette_step() -> int:
    """The largest change of any channel between neighbouring grey levels of the jet scale."""
    levels = np.arange(1, 256, dtype=np.float32).reshape(1, -1)  # grey level = depth here
    jet = depth_to_jet(levels, 255.0).astype(np.int64)[0]
    return int(np.abs(np.diff(jet, axis=0)).max())


def _colour_blocks(rgb: np.ndarray, depth: np.ndarray | None, max_range_m: float) -> list[Any]:
    # without its depth twin, any pixel may flip
    knife = colour_bound(depth, max_range_m) if depth is not None else rgb.any(axis=2)
    step = _palette_step()
    out: list[Any] = []
    for rs, cs in _block_slices(*rgb.shape[:2]):
        rows, cols = np.nonzero(rgb[rs, cs].any(axis=2))
        sums = rgb[rs, cs][rows, cols].astype(np.int64).sum(axis=0)
        flips = int(knife[rs, cs].sum())
        out.append(
            [
                len(rows),
                *(int(v) for v in sums),
                flips * step,
                int((cols + cs.start).sum()),
                int((rows + rs.start).sum()),
            ]
        )
    return out


def compare_image_moments(got: dict[str, Any], want: dict[str, Any]) -> list[str]:
    """Differences between two `moments_of` digests: counts, sizes, pixels and positions
    exactly, value sums within the larger of the two bounds (the module docstring)."""
    out = [
        f"/counts/{t}: {got['counts'].get(t)}, golden {want['counts'].get(t)}"
        for t in sorted(set(got["counts"]) | set(want["counts"]))
        if got["counts"].get(t) != want["counts"].get(t)
    ]
    for topic in sorted(set(got["images"]) | set(want["images"])):
        g_rows, w_rows = got["images"].get(topic, []), want["images"].get(topic, [])
        if [r[:3] for r in g_rows] != [r[:3] for r in w_rows]:
            out.append(f"/images/{topic}: images (log time, width, height) differ")
            continue
        for i, (g, w) in enumerate(zip(g_rows, w_rows, strict=True)):
            out += [f"/images/{topic}[{i}] (log time {g[0]}) {d}" for d in _block_diffs(g, w)]
    return out


def _block_diffs(got: list[Any], want: list[Any]) -> list[str]:
    out = []
    for b, (g, w) in enumerate(zip(got[3], want[3], strict=True)):
        where = f"block {divmod(b, BLOCKS[1])}"
        exact = [0, -2, -1]  # pixels, column sum, row sum
        sums = slice(1, len(g) - 3)
        bound = max(g[-3], w[-3]) + (SUM_ROUNDING_MM if len(g) == 5 else 0)
        if [g[k] for k in exact] != [w[k] for k in exact]:
            out.append(
                f"{where}: pixels, column and row sums {[g[k] for k in exact]}, golden "
                f"{[w[k] for k in exact]}"
            )
        elif any(abs(a - c) > bound for a, c in zip(g[sums], w[sums], strict=True)):
            out.append(f"{where}: sums {g[sums]}, golden {w[sums]} (bound {bound:g})")
    return out


def boxes_messages(path: Path, suffix: str) -> list[BoxesMessage]:
    """The decoded PedestrianBoxes messages of the topics ending in `suffix`, in log order."""
    reader = LogReader(path)
    reader.survey()
    out = []
    for item in reader.stream():
        if isinstance(item, RawMessage):
            channel = reader.channel(item.channel_id)
            if channel is not None and channel.topic.endswith(suffix):
                decoded = reader.decode(item)
                assert isinstance(decoded, BoxesMessage)
                out.append(decoded)
    return out


def box_rows(messages: list[BoxesMessage]) -> list[dict[str, Any]]:
    """Per message its stamp, and each box as [x_min, y_min, x_max, y_max, score, source,
    track_id, range_m]."""
    return [
        {
            "stamp_ns": m.stamp_ns,
            "boxes": [
                [round(float(v), DECIMALS) for v in m.boxes.xyxy[i]]
                + [
                    round(float(m.boxes.score[i]), DECIMALS),
                    int(m.boxes.source[i]),
                    int(m.boxes.track_id[i]),
                    round(float(m.boxes.range_m[i]), DECIMALS),
                ]
                for i in range(len(m.boxes))
            ],
        }
        for m in messages
    ]


def scene_rows(path: Path, topic: str = "/pedestrians/scene") -> list[dict[str, Any]]:
    """Per SceneUpdate (or ROS 2 MarkerArray): its log time, and each cube as [entity id, x,
    y, z (m), label] (a marker's entity id: its id, the track's, as a single camera's
    SceneUpdate names it)."""
    out = []
    factories = [ProtobufDecoders(), Ros2Decoders()]
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=factories)
        for _, _, message, decoded in reader.iter_decoded_messages(
            topics=[topic], log_time_order=True
        ):
            cubes = []
            if hasattr(decoded, "markers"):  # visualization_msgs/msg/MarkerArray
                labels = {m.id: m.text for m in decoded.markers if m.type == MARKER_TEXT}
                for m in decoded.markers:
                    if m.type == MARKER_CUBE:
                        p = m.pose.position
                        xyz = (round(v, DECIMALS) for v in (p.x, p.y, p.z))
                        cubes.append([str(m.id), *xyz, labels.get(m.id, "")])
            else:
                for entity in decoded.entities:
                    for cube in entity.cubes:
                        p = cube.pose.position
                        label = " ".join(t.text for t in entity.texts)
                        xyz = (round(v, DECIMALS) for v in (p.x, p.y, p.z))
                        cubes.append([entity.id, *xyz, label])
            out.append({"log_time": message.log_time, "cubes": cubes})
    return out


@dataclass(frozen=True)
class BoxTolerance:
    """How far a box may lie from its golden twin: far above what another CPU's rounding does
    to the detector's float32 output (~1e-4 px, 1e-5 in score), below what a real change does
    (a box one pixel off, a score on another scale, a range from other points)."""

    px: float = 0.05
    score: float = 0.002
    range_m: float = 0.01


def compare_box_rows(
    got: list[dict[str, Any]], want: list[dict[str, Any]], tol: BoxTolerance | None = None
) -> list[str]:
    """Differences between two `box_rows` lists: the same stamps, and per message the same
    boxes (paired by position, any order) with the same source and track id, within `tol`."""
    tol = tol or BoxTolerance()
    g_stamps, w_stamps = [m["stamp_ns"] for m in got], [m["stamp_ns"] for m in want]
    if g_stamps != w_stamps:
        return [f"stamps differ: {len(g_stamps)} messages, golden {len(w_stamps)}"]
    out = []
    for g, w in zip(got, want, strict=True):
        out += [
            f"stamp {g['stamp_ns']}: {d}" for d in _box_differences(g["boxes"], w["boxes"], tol)
        ]
    return out


def _box_differences(got: list[list[Any]], want: list[list[Any]], tol: BoxTolerance) -> list[str]:
    if not got and not want:
        return []
    cost = np.full((len(got), len(want)), np.inf)
    for i, a in enumerate(got):
        for j, b in enumerate(want):
            cost[i, j] = max(abs(x - y) for x, y in zip(a[:4], b[:4], strict=True))
    pairs: list[tuple[int, int]] = []
    if len(got) and len(want):
        rows, cols = linear_sum_assignment(np.minimum(cost, 1e9))
        pairs = [(int(i), int(j)) for i, j in zip(rows, cols, strict=True)]
    out = []
    for i, j in pairs:
        a, b = got[i], want[j]
        if cost[i, j] > tol.px:
            out.append(f"box {a[:4]} is {cost[i, j]:.4f} px from the golden {b[:4]}")
        if abs(a[4] - b[4]) > tol.score:
            out.append(f"box {a[:4]} scores {a[4]}, golden {b[4]}")
        if a[5:7] != b[5:7]:
            out.append(f"box {a[:4]} has source, track id {a[5:7]}, golden {b[5:7]}")
        if abs(a[7] - b[7]) > tol.range_m:
            out.append(f"box {a[:4]} at {a[7]} m, golden {b[7]} m")
    out += [
        f"box {got[i]} is not in the golden file"
        for i in set(range(len(got))) - {p[0] for p in pairs}
    ]
    out += [
        f"golden box {want[j]} is missing" for j in set(range(len(want))) - {p[1] for p in pairs}
    ]
    return out


CUBE_TOLERANCE_M = 0.001
"""Cube positions may differ by a millimetre (they are medians of LiDAR points)."""


def compare_scene_rows(got: list[dict[str, Any]], want: list[dict[str, Any]]) -> list[str]:
    """Cubes: the same entities and labels, positions within a millimetre."""
    if [m["log_time"] for m in got] != [m["log_time"] for m in want]:
        return [f"scene updates differ: {len(got)}, golden {len(want)}"]
    out = []
    for g, w in zip(got, want, strict=True):
        gc, wc = sorted(g["cubes"]), sorted(w["cubes"])
        if [c[0] for c in gc] != [c[0] for c in wc] or [c[4] for c in gc] != [c[4] for c in wc]:
            out.append(f"log time {g['log_time']}: cubes {gc}, golden {wc}")
            continue
        for a, b in zip(gc, wc, strict=True):
            if max(abs(x - y) for x, y in zip(a[1:4], b[1:4], strict=True)) > CUBE_TOLERANCE_M:
                out.append(f"log time {g['log_time']}: cube {a} vs golden {b}")
    return out


def pipeline_outputs(path: Path) -> dict[str, Any]:
    """What a golden file of a ped-annotate run holds: detections, tracks and cubes."""
    return {
        "detections": box_rows(boxes_messages(path, "/pedestrians/detections")),
        "tracks": box_rows(boxes_messages(path, "/pedestrians/tracks")),
        "scene": scene_rows(path),
    }


def compare_pipeline_outputs(got: dict[str, Any], want: dict[str, Any]) -> list[str]:
    out = [f"detections: {d}" for d in compare_box_rows(got["detections"], want["detections"])]
    out += [f"tracks: {d}" for d in compare_box_rows(got["tracks"], want["tracks"])]
    return out + [f"scene: {d}" for d in compare_scene_rows(got["scene"], want["scene"])]
