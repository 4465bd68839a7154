"""Example frames of an annotated log, like the paper's figures: the camera image with the
detections (green), tracks (cyan, labelled with id and range) and truth (thin yellow) on
top, and the jet depth image of `C/depth` (dilated a little for viewing) below.

`choose_frames` picks, per camera, the frames with the most counted truth boxes (ties: the
earlier), at least `FrameConfig.min_gap` truth frames apart so the examples differ;
`render_frames` reads the picked images, depth images and boxes in one pass and writes
one PNG per frame.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from mcaptools.depth import depth_to_jet
from mcaptools.errors import DecodeError, InputError, OutputError
from mcaptools.eval.truth import ByStamp, ignored
from mcaptools.io.decode import plain_image
from mcaptools.io.read import LogReader, RawMessage
from mcaptools.names import DEPTH, DETECTIONS, TRACKS, TRUTH
from mcaptools.types import Boxes, BoxesMessage, CameraFrame, Float32Array, UInt8Array

Colour = tuple[int, int, int]
DEPTH_SUFFIX = DEPTH
BOXES_SUFFIXES = (TRUTH, DETECTIONS, TRACKS)


@dataclass(frozen=True)
class FrameConfig:
    per_camera: int = 4
    min_gap: int = 5
    """Picked frames are at least this many truth frames apart (where the log allows)."""
    depth_max_range_m: float = 80.0
    """As `PipelineConfig.depth_max_range_m`: the far (blue) end of the jet colours."""
    dilate_px: int = 2
    detection: Colour = (0, 255, 0)
    track: Colour = (0, 255, 255)
    truth: Colour = (255, 255, 0)
    ignored_truth: Colour = (128, 128, 0)
    box_px: int = 2
    truth_px: int = 1
    font_scale: float = 0.45


@dataclass
class _Frame:
    rgb: UInt8Array | None = None
    depth: Float32Array | None = None
    boxes: dict[str, Boxes] = field(default_factory=dict)


def choose_frames(
    truth: Mapping[str, ByStamp], config: FrameConfig | None = None
) -> dict[str, list[int]]:
    """Per camera, up to `per_camera` stamps (in time order) with the most counted truth."""
    config = config or FrameConfig()
    picks: dict[str, list[int]] = {}
    for camera, by_stamp in sorted(truth.items()):
        stamps = sorted(by_stamp)
        counted = [int((~ignored(by_stamp[s])).sum()) for s in stamps]
        order = sorted(range(len(stamps)), key=lambda i: (-counted[i], i))
        chosen: list[int] = []
        for i in order:
            if len(chosen) == config.per_camera or counted[i] == 0:
                break
            if all(abs(i - j) >= config.min_gap for j in chosen):
                chosen.append(i)
        picks[camera] = [stamps[i] for i in sorted(chosen)]
    return picks


def render_frames(
    path: Path, picks: Mapping[str, Sequence[int]], out: Path, config: FrameConfig | None = None
) -> list[Path]:
    """One PNG per picked (camera, stamp) under `out`; frames whose image is missing from
    the log are skipped. A camera none of whose picked frames has a depth image (a
    camera-only log) gets its images alone, without the depth panel. Returns the paths
    written, cameras sorted, stamps in order."""
    config = config or FrameConfig()
    frames = _read(path, picks)
    written = []
    try:
        out.mkdir(parents=True, exist_ok=True)
        for camera in sorted(picks):
            panel = any(f.depth is not None for f in frames[camera].values())
            for stamp in picks[camera]:
                frame = frames[camera].get(stamp)
                if frame is None or frame.rgb is None:
                    continue
                target = out / f"{_slug(camera)}_{stamp}.png"
                bgr = cv2.cvtColor(
                    compose(frame.rgb, frame.depth, frame.boxes, config, panel),
                    cv2.COLOR_RGB2BGR,
                )
                if not cv2.imwrite(str(target), bgr):
                    raise OSError("cv2.imwrite failed")
                written.append(target)
    except OSError as err:
        raise OutputError(
            f"{out}: cannot write the example frames ({err}); choose a writable folder"
        ) from err
    return written


def compose(
    rgb: UInt8Array,
    depth: Float32Array | None,
    boxes: Mapping[str, Boxes],
    config: FrameConfig,
    panel: bool = True,
) -> UInt8Array:
    """(2H, W, 3) RGB: the annotated camera image above the jet depth image (black where
    the log has no depth image for the frame); without `panel`, the (H, W, 3) image alone."""
    top = np.ascontiguousarray(rgb, dtype=np.uint8).copy()
    truth = boxes.get(TRUTH, Boxes.empty())
    mask = ignored(truth)
    _draw(top, truth.xyxy[~mask], config.truth, config.truth_px)
    _draw(top, truth.xyxy[mask], config.ignored_truth, config.truth_px)
    _draw(
        top,
        boxes.get(DETECTIONS, Boxes.empty()).xyxy,
        config.detection,
        config.box_px,
    )
    tracks = boxes.get(TRACKS, Boxes.empty())
    _draw(top, tracks.xyxy, config.track, config.box_px)
    for box, track_id, range_m in zip(tracks.xyxy, tracks.track_id, tracks.range_m, strict=True):
        label = (
            f"{track_id} {range_m:.1f} m" if np.isfinite(range_m) and range_m > 0 else f"{track_id}"
        )
        _label(top, label, box, config)
    if not panel:
        return top
    h, w = top.shape[:2]
    if depth is not None and depth.shape == (h, w):
        bottom = depth_to_jet(depth, config.depth_max_range_m, dilate_px=config.dilate_px)
    else:
        bottom = np.zeros_like(top)
    return np.asarray(np.vstack([top, bottom]), np.uint8)


def _draw(image: UInt8Array, xyxy: np.ndarray, colour: Colour, thickness: int) -> None:
    for x0, y0, x1, y1 in np.round(xyxy).astype(int):
        cv2.rectangle(image, (x0, y0), (x1, y1), colour, thickness)


def _label(image: UInt8Array, text: str, box: np.ndarray, config: FrameConfig) -> None:
    font = cv2.FONT_HERSHEY_SIMPLEX
    (tw, th), base = cv2.getTextSize(text, font, config.font_scale, 1)
    x, y = int(np.rint(box[0])), max(th + base, int(np.rint(box[1])))
    cv2.rectangle(image, (x, y - th - base), (x + tw, y), config.track, cv2.FILLED)
    cv2.putText(image, text, (x, y - base), font, config.font_scale, (0, 0, 0), 1, cv2.LINE_AA)


def _slug(topic: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", topic).strip("_") or "camera"


def _read(path: Path, picks: Mapping[str, Sequence[int]]) -> dict[str, dict[int, _Frame]]:
    """The picked frames' images, depth images and boxes, in one pass over `path`."""
    frames = {camera: {s: _Frame() for s in stamps} for camera, stamps in picks.items()}
    reader = LogReader(path)
    reader.survey()
    for item in reader.stream():
        if not isinstance(item, RawMessage):
            continue
        channel = reader.channel(item.channel_id)
        if channel is None:
            continue
        _take(reader, item, channel.topic, channel.kind, frames)
    if reader.truncated:
        raise InputError(f"{path}: {reader.truncated}; repair or re-record the log")
    return frames


def _take(
    reader: LogReader,
    item: RawMessage,
    topic: str,
    kind: str | None,
    frames: dict[str, dict[int, _Frame]],
) -> None:
    if topic in frames and kind == "image":
        header = reader.decode_header(item)
        if header is not None and header.stamp_ns in frames[topic]:
            decoded = reader.decode(item)
            if isinstance(decoded, CameraFrame):
                frames[topic][header.stamp_ns].rgb = decoded.rgb
        return
    if topic.endswith(DEPTH_SUFFIX) and topic[: -len(DEPTH_SUFFIX)] in frames:
        channel = reader.channel(item.channel_id)
        try:
            image = plain_image(channel.message_encoding if channel else "", item.data)
        except DecodeError:  # a damaged message: no depth for this frame, not a failure
            return
        frame = frames[topic[: -len(DEPTH_SUFFIX)]].get(image.stamp_ns)
        depth = image.depth()
        if frame is not None and depth is not None:
            frame.depth = depth
        return
    if kind != "boxes":
        return
    suffix = next((s for s in BOXES_SUFFIXES if topic.endswith(s)), None)
    if suffix is None or topic[: -len(suffix)] not in frames:
        return
    decoded = reader.decode(item)
    if isinstance(decoded, BoxesMessage):
        frame = frames[topic[: -len(suffix)]].get(decoded.stamp_ns)
        if frame is not None:
            frame.boxes[suffix] = decoded.boxes
