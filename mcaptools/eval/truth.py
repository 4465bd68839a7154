"""Which truth boxes count, and reading boxes channels back from an annotated log.

The "reasonable" subset of the Caltech protocol: a truth box counts when it is at least
`MIN_HEIGHT_PX` tall and, where its visibility is given (> 0), at least `MIN_VISIBILITY`
visible. The others are ignored: not a miss when missed, and a detection on one is neither a
true nor a false positive (`mcaptools.eval.matching.match_frame`'s `ignore`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mcaptools.errors import InputError
from mcaptools.io.read import LogReader, RawMessage, RawMetadata
from mcaptools.names import TRUTH, TRUTH_IGNORE
from mcaptools.types import BoolArray, Boxes, BoxesMessage

MIN_HEIGHT_PX = 25.0
MIN_VISIBILITY = 0.5
TRUTH_SUFFIX = TRUTH
IGNORE_SUFFIX = TRUTH_IGNORE
"""Distractors (MOTChallenge: non-pedestrian classes, flag 0), beside the truth of a camera."""


def ignored(truth: Boxes) -> BoolArray:
    """Truth boxes outside the reasonable subset (too small, or visibility given and < 0.5)."""
    height = truth.xyxy[:, 3] - truth.xyxy[:, 1]
    low_vis = (truth.visibility > 0) & (truth.visibility < MIN_VISIBILITY)
    return np.asarray((height < MIN_HEIGHT_PX) | low_vis, bool)


ByStamp = dict[int, Boxes]


@dataclass
class LogBoxes:
    """Boxes channels of one log: `channels[suffix][camera topic][stamp_ns]`, and its
    metadata records by name."""

    channels: dict[str, dict[str, ByStamp]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)


def read_boxes(path: Path, suffixes: tuple[str, ...]) -> LogBoxes:
    """One pass over `path`: every boxes channel whose topic ends with one of `suffixes`
    (longest suffix first wins), keyed by the camera topic before the suffix."""
    reader = LogReader(path)
    reader.survey()
    out = LogBoxes(channels={s: {} for s in suffixes})
    ordered = sorted(suffixes, key=len, reverse=True)
    for item in reader.stream():
        if isinstance(item, RawMetadata):
            out.metadata[item.name] = item.metadata
            continue
        if not isinstance(item, RawMessage):
            continue
        channel = reader.channel(item.channel_id)
        if channel is None or channel.kind != "boxes":
            continue
        suffix = next((s for s in ordered if channel.topic.endswith(s)), None)
        if suffix is None:
            continue
        decoded = reader.decode(item)
        if isinstance(decoded, BoxesMessage):
            camera = channel.topic[: -len(suffix)]
            out.channels[suffix].setdefault(camera, {})[decoded.stamp_ns] = decoded.boxes
    if reader.truncated:
        raise InputError(f"{path}: {reader.truncated}; repair or re-record the log")
    return out
