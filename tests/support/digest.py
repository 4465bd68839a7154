"""What ped-annotate wrote, as plain numbers for golden files, and their comparisons.

Images become integer moments that any real change moves and last-bit rounding does not:
a depth image (32FC1) its valid pixels, the sum of their depths in millimetres and the sums of
their columns and rows (a point one pixel off moves the sums; a nearest-wins that keeps the far
point moves the millimetres); a colour image (rgb8) its non-black pixels, the sums of each
channel and of their columns and rows. Boxes keep their coordinates, score, source, track id
and range, compared within `BoxTolerance`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders
from scipy.optimize import linear_sum_assignment  # type: ignore[import-untyped]

from mcaptools.io.decode import plain_image
from mcaptools.io.decode.common import PlainImage
from mcaptools.io.read import LogReader, RawMessage
from mcaptools.io.ros2msg import MARKER_CUBE, MARKER_TEXT
from mcaptools.types import BoxesMessage

IMAGE_SUFFIXES = ("/depth", "/range_image", "/depth_color")
DECIMALS = 4
"""Decimal places kept in golden files (pixels, scores, metres): far finer than the
tolerances, so the file shows what moved."""


def image_moments(path: Path) -> dict[str, Any]:
    """Per topic, the message count; per new image channel, a row per image: [log_time, width,
    height, pixels with a value, then the sums described in the module docstring]."""
    out: dict[str, Any] = {"counts": {}, "images": {}}
    with path.open("rb") as f:
        reader = make_reader(f)
        for _, channel, message in reader.iter_messages(log_time_order=True):
            out["counts"][channel.topic] = out["counts"].get(channel.topic, 0) + 1
            if channel.topic.endswith(IMAGE_SUFFIXES):
                img = plain_image(channel.message_encoding, message.data)
                row = [message.log_time, img.width, img.height, *_moments(img)]
                out["images"].setdefault(channel.topic, []).append(row)
    return out


def _moments(img: PlainImage) -> list[int]:
    depth = img.depth()
    if depth is not None:
        rows, cols = np.nonzero(depth > 0)
        mm = np.round(depth[rows, cols].astype(np.float64) * 1000).astype(np.int64)
        return [len(rows), int(mm.sum()), int(cols.sum()), int(rows.sum())]
    rgb = img.rgb()
    assert rgb is not None, f"{img.encoding} image of {img.width}x{img.height}"
    rows, cols = np.nonzero(rgb.any(axis=2))
    sums = rgb[rows, cols].astype(np.int64).sum(axis=0)
    return [len(rows), *(int(v) for v in sums), int(cols.sum()), int(rows.sum())]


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
