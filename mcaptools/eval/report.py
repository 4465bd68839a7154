"""`mcaptools eval`: an annotated log's detections or tracks against its ground truth.

Cameras are the topics C with a `C/pedestrians/truth` channel (`EvalConfig.truth_suffix`);
the evaluated channel is `C/pedestrians/detections` or `C/pedestrians/tracks`. The images
evaluated are the truth messages' stamps (an image without a truth message is not
annotated, so it is not counted); boxes of the evaluated channel are taken at the same stamp.
Truth outside the reasonable subset (`mcaptools.eval.truth.ignored`) and the distractors of
`C/pedestrians/truth_ignore` are ignored. Per camera and overall:

* TP, FP, FN, accuracy, precision, recall at IoU 0.5 of the boxes standardised to Caltech's
  aspect ratio 0.41 (`mcaptools.eval.matching`);
* the MR-FPPI curve and LAMR from the boxes' scores (`mcaptools.eval.mrfppi`);
* for tracks, MOTA, IDF1 and HOTA (`mcaptools.eval.mot`; cameras are separate sequences,
  combined as TrackEval combines sequences), and where the tracks' misses are: of the truth
  boxes the tracks miss, how many the same run's detections found in that image
  (`Result.missed_detected`: the tracker's share; the rest no detection found, so no tracker
  rule could have reported them).

A simulated log's `mcaptools.simulate` metadata names its lighting; the figures are then
also given under that lighting (one log has one lighting; combine several logs' JSON for
the day/night comparison).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mcaptools.errors import InputError, OutputError, UsageError
from mcaptools.eval.frames import FrameConfig, choose_frames, render_frames
from mcaptools.eval.matching import (
    ASPECT_RATIO,
    IGNORED,
    IOU_THRESHOLD,
    Counts,
    FrameMatch,
    match_frame,
)
from mcaptools.eval.mot import (
    MotConfig,
    MotMetrics,
    TrackFrame,
    combine,
    evaluate,
    metrics_dict,
)
from mcaptools.eval.mrfppi import MrFppiCurve, curve_from_scores, reference_fppi
from mcaptools.eval.plots import plot_mr_fppi, plot_unavailable
from mcaptools.eval.truth import IGNORE_SUFFIX, TRUTH_SUFFIX, ByStamp, ignored, read_boxes
from mcaptools.names import DETECTIONS
from mcaptools.types import BoolArray, Boxes, BoxSource, FloatArray, IntArray

SIM_METADATA = "mcaptools.simulate"
Channel = Literal["detections", "tracks"]


@dataclass(frozen=True)
class EvalConfig:
    truth_suffix: str = TRUTH_SUFFIX
    channel: Channel = "detections"
    iou_threshold: float = IOU_THRESHOLD
    aspect_ratio: float | None = ASPECT_RATIO
    """Width over height the boxes are standardised to before matching (Caltech's; None: as
    given, `mcaptools.eval.matching`)."""


@dataclass(frozen=True)
class Result:
    """One camera's (or all cameras') figures: counts, the scored boxes behind the curve
    (ignored ones dropped) and, for tracks, the tracking metrics."""

    counts: Counts
    scores: FloatArray
    is_tp: BoolArray
    mot: MotMetrics | None
    sources: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    """The `BoxSource` of each scored box (beside `scores`): where the true and false ones
    come from (`by_source`)."""
    missed_detected: int | None = None
    """Tracks only, where the log has detections: the truth boxes the tracks missed that
    the detections matched in the same image."""

    @property
    def curve(self) -> MrFppiCurve:
        c = self.counts
        return curve_from_scores(self.scores, self.is_tp, c.tp + c.fn, c.images)


@dataclass(frozen=True)
class EvalReport:
    path: Path
    channel: Channel
    cameras: dict[str, Result]
    overall: Result
    lighting: str | None
    truth: dict[str, ByStamp] = field(default_factory=dict)
    iou_threshold: float = IOU_THRESHOLD
    """The truth boxes per camera and stamp (to pick the example frames)."""


PLOT_NAME = "mr_fppi.png"
FRAMES_DIR = "frames"


def _frames(
    truth: dict[int, Boxes], found: dict[int, Boxes], distractors: dict[int, Boxes]
) -> list[tuple[Boxes, Boxes, BoolArray]]:
    """(boxes, truth with distractors appended, ignore mask) at each truth stamp, in order."""
    out = []
    for stamp in sorted(truth):
        t, d = truth[stamp], distractors.get(stamp, Boxes.empty())
        mask = np.concatenate([ignored(t), np.ones(len(d), bool)])
        out.append((found.get(stamp, Boxes.empty()), Boxes.concat([t, d]), mask))
    return out


def _matched(match: FrameMatch) -> set[int]:
    """The truth rows `match` took."""
    return {int(j) for j in match.truth_of if j >= 0}


def _camera(
    frames: list[tuple[Boxes, Boxes, BoolArray]],
    config: EvalConfig,
    detections: list[Boxes] | None = None,
) -> Result:
    """One camera's figures; `detections` (tracks only: the detections at the same stamps)
    tell which of the tracks' misses a detection found."""
    matches: list[FrameMatch] = []
    for boxes, truth, mask in frames:
        matches.append(match_frame(boxes, truth, config.iou_threshold, mask, config.aspect_ratio))
    missed_detected = None
    if detections is not None:
        missed_detected = 0
        for (_, truth, mask), match, found in zip(frames, matches, detections, strict=True):
            by_detections = match_frame(
                found, truth, config.iou_threshold, mask, config.aspect_ratio
            )
            missed_detected += len(_matched(by_detections) - _matched(match))
    kept = [m.truth_of != IGNORED for m in matches]
    scores = [f[0].score[k] for f, k in zip(frames, kept, strict=True)]
    sources = [f[0].source[k] for f, k in zip(frames, kept, strict=True)]
    flags = [m.truth_of[k] >= 0 for m, k in zip(matches, kept, strict=True)]
    mot = None
    if config.channel == "tracks":
        sequence = [TrackFrame(t, b, mask) for b, t, mask in frames]
        mot = evaluate(sequence, MotConfig(iou_threshold=config.iou_threshold))
    return Result(
        Counts(
            tp=sum(m.tp for m in matches),
            fp=sum(m.fp for m in matches),
            fn=sum(m.fn for m in matches),
            images=len(matches),
        ),
        np.concatenate([np.zeros(0), *scores]),
        np.concatenate([np.zeros(0, bool), *flags]),
        mot,
        np.concatenate([np.zeros(0, np.int64), *sources]).astype(np.int64),
        missed_detected,
    )


def _overall(parts: list[Result]) -> Result:
    c = [p.counts for p in parts]
    mots = [p.mot for p in parts if p.mot is not None]
    found = [p.missed_detected for p in parts if p.missed_detected is not None]
    return Result(
        Counts(
            sum(x.tp for x in c),
            sum(x.fp for x in c),
            sum(x.fn for x in c),
            sum(x.images for x in c),
        ),
        np.concatenate([p.scores for p in parts]),
        np.concatenate([p.is_tp for p in parts]),
        combine(mots) if mots else None,
        np.concatenate([np.zeros(0, np.int64), *(p.sources for p in parts)]),
        sum(found) if found else None,
    )


def evaluate_log(path: Path, config: EvalConfig | None = None) -> EvalReport:
    """The figures of `path` (see the module docstring); InputError when it has no truth."""
    config = config or EvalConfig()
    channel_suffix = f"/pedestrians/{config.channel}"
    tracks = config.channel == "tracks"  # the detections too: which of its misses they found
    suffixes = (
        config.truth_suffix,
        IGNORE_SUFFIX,
        channel_suffix,
        *((DETECTIONS,) if tracks else ()),
    )
    boxes = read_boxes(path, suffixes)
    truth = boxes.channels[config.truth_suffix]
    if not truth:
        raise InputError(
            f"{path}: no truth channel (no topic ends with {config.truth_suffix!r}); evaluate "
            "a simulated or converted log after ped-annotate, or name the truth with "
            "--truth-topic"
        )
    found = boxes.channels[channel_suffix]
    if not found:
        raise InputError(
            f"{path}: no {channel_suffix} channel beside the truth; run ped-annotate on the log "
            "first and evaluate its output"
        )
    distractors = boxes.channels[IGNORE_SUFFIX]
    detected = boxes.channels[DETECTIONS] if tracks else {}
    cameras = {}
    for camera, t in sorted(truth.items()):
        frames = _frames(t, found.get(camera, {}), distractors.get(camera, {}))
        detections = None
        if camera in detected:
            detections = [detected[camera].get(stamp, Boxes.empty()) for stamp in sorted(t)]
        try:
            cameras[camera] = _camera(frames, config, detections)
        except UsageError as err:  # tracks against truth without ids
            raise InputError(f"{path}: camera {camera}: {err}") from err
    lighting = boxes.metadata.get(SIM_METADATA, {}).get("lighting")
    overall = _overall(list(cameras.values()))
    return EvalReport(
        path, config.channel, cameras, overall, lighting, dict(truth), config.iou_threshold
    )


# -- output -------------------------------------------------------------------------------


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def by_source(r: Result) -> dict[str, dict[str, int]]:
    """{source name: {"TP": n, "FP": n}} of the scored boxes, for each source among them, in
    `BoxSource` order (RGB, DEPTH, FUSED, PREDICTED): which sensor the false boxes are of."""
    out = {}
    for source in BoxSource:
        of = r.sources == int(source)
        if of.any():
            tp = int(np.count_nonzero(r.is_tp[of]))
            out[source.name] = {"TP": tp, "FP": int(np.count_nonzero(of)) - tp}
    return out


def by_source_line(r: Result) -> str:
    """`by_source` in one line: "by source: FUSED 10 TP / 3 FP, RGB 5 / 20, ..."."""
    parts = [f"{name} {c['TP']} / {c['FP']}" for name, c in by_source(r).items()]
    return "true / false boxes by source: " + (", ".join(parts) if parts else "none")


def misses_line(r: Result) -> str | None:
    """Where the tracks' misses are, in one line (None: not tracks, or no detections)."""
    if r.missed_detected is None:
        return None
    return (
        f"of the {r.counts.fn} truth boxes the tracks miss, the detections found "
        f"{r.missed_detected} (the tracker's share; no detection found the other "
        f"{r.counts.fn - r.missed_detected})"
    )


def result_dict(r: Result) -> dict[str, Any]:
    c, curve = r.counts, r.curve
    out: dict[str, Any] = {
        "images": c.images,
        "truths": c.tp + c.fn,
        "TP": c.tp,
        "FP": c.fp,
        "FN": c.fn,
        "accuracy": c.accuracy,
        "precision": c.precision,
        "recall": c.recall,
        "LAMR": _finite(curve.lamr),
        "MR_at_reference_FPPI": {
            f"{f:.4g}": float(m)
            for f, m in zip(reference_fppi(), curve.miss_rate_at(reference_fppi()), strict=True)
        },
        "MR_FPPI": {
            "threshold": curve.thresholds.tolist(),
            "fppi": curve.fppi.tolist(),
            "miss_rate": curve.miss_rate.tolist(),
        },
    }
    out["by_source"] = by_source(r)
    if r.missed_detected is not None:
        out["missed_found_by_detections"] = r.missed_detected
    if r.mot is not None:
        out["tracking"] = metrics_dict(r.mot)
    return out


def report_dict(report: EvalReport) -> dict[str, Any]:
    overall = result_dict(report.overall)
    return {
        "log": str(report.path),
        "channel": report.channel,
        "iou_threshold": report.iou_threshold,
        "lighting": report.lighting,
        "cameras": {name: result_dict(r) for name, r in report.cameras.items()},
        "overall": overall,
        "by_lighting": {report.lighting: overall} if report.lighting else {},
    }


COLUMNS = ("images", "truths", "TP", "FP", "FN", "accuracy", "precision", "recall", "LAMR")
TRACK_COLUMNS = ("MOTA", "IDF1", "HOTA", "IDSW")


def table_rows(report: EvalReport) -> tuple[list[str], list[list[str]]]:
    """Header and rows (one per camera, then "overall") of the printed table."""
    columns = list(COLUMNS) + (list(TRACK_COLUMNS) if report.channel == "tracks" else [])
    rows = []
    named = [*report.cameras.items(), ("overall", report.overall)]
    for name, r in named:
        d = result_dict(r)
        # the tracking metrics have TP, FP and FN of their own (CLEAR MOT's matching); the
        # table's are those its precision and recall come from
        tracking = d.get("tracking", {})
        rows.append([name, *(_cell(d[c] if c in COLUMNS else tracking.get(c)) for c in columns)])
    return ["camera", *columns], rows


def _cell(value: object) -> str:
    if value is None:
        return "-"
    if isinstance(value, float) and not value.is_integer():
        return f"{value:.3f}"
    if isinstance(value, float):
        return str(int(value))
    return str(value)


def summary_markdown(
    report: EvalReport,
    plot: Path | None = None,
    frames: Sequence[Path] = (),
    out: Path | None = None,
) -> str:
    """The table, then the plot and example frames (paths relative to `out`) where given,
    or the note saying why there is no plot."""
    header, rows = table_rows(report)
    lines = [
        f"# Evaluation of `{report.path.name}`: {report.channel}",
        "",
        f"IoU {report.iou_threshold:g}; truth: the reasonable subset (height >= 25 px, "
        "visibility >= 0.5 where given), distractors ignored; LAMR over nine FPPI points in "
        "[1e-2, 1e0]." + (f" Lighting: {report.lighting}." if report.lighting else ""),
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
        *("| " + " | ".join(row) + " |" for row in rows),
        "",
        f"Overall, {by_source_line(report.overall)}.",
        *([f"Overall, {m}.", ""] if (m := misses_line(report.overall)) else [""]),
        "The MR-FPPI curves' points are in metrics.json.",
        "",
        *_pictures(plot, frames, out),
    ]
    return "\n".join(lines) + "\n"


def _pictures(plot: Path | None, frames: Sequence[Path], out: Path | None) -> list[str]:
    def rel(p: Path) -> str:
        return p.relative_to(out).as_posix() if out is not None else p.as_posix()

    note = plot_unavailable()
    lines = [f"![MR-FPPI]({rel(plot)})" if plot is not None else f"Note: {note}.", ""]
    if frames:
        lines += [
            "## Example frames",
            "",
            "Detections green, tracks cyan (id, range), truth thin yellow (dark: ignored); "
            "below, the LiDAR depth image (jet: near red, far blue).",
            "",
        ]
        lines += [f"![{p.stem}]({rel(p)})" for p in frames]
    return lines


def plot_curves(report: EvalReport) -> dict[str, MrFppiCurve]:
    """The curves of the plot: each camera, then "overall" (only when there are several)."""
    curves = {name: r.curve for name, r in report.cameras.items()}
    if len(curves) > 1:
        curves["overall"] = report.overall.curve
    return curves


def write_report(
    report: EvalReport, out: Path, frame_config: FrameConfig | None = None
) -> list[Path]:
    """`out`/metrics.json, summary.md, the MR-FPPI plot (when matplotlib is installed: see
    `mcaptools.eval.plots.plot_unavailable`) and the example frames under `out`/frames;
    returns the paths written."""
    metrics, summary = out / "metrics.json", out / "summary.md"
    try:
        out.mkdir(parents=True, exist_ok=True)
        metrics.write_text(json.dumps(report_dict(report), indent=1) + "\n")
    except OSError as err:
        raise OutputError(
            f"{out}: cannot write the report ({err}); choose a writable folder"
        ) from err
    plot = None
    if plot_unavailable() is None:
        plot = plot_mr_fppi(plot_curves(report), out / PLOT_NAME)
    picks = choose_frames(report.truth, frame_config)
    frames = render_frames(report.path, picks, out / FRAMES_DIR, frame_config)
    try:
        summary.write_text(summary_markdown(report, plot, frames, out))
    except OSError as err:
        raise OutputError(
            f"{out}: cannot write the report ({err}); choose a writable folder"
        ) from err
    return [metrics, summary, *([plot] if plot else []), *frames]
