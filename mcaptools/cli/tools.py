"""The toolkit's commands around ped-annotate: simulate, convert, detect, info, eval, export,
layout."""

from __future__ import annotations

from collections.abc import Callable
from enum import Enum
from pathlib import Path
from typing import Annotated, TypeVar

import typer
from rich.table import Table

from mcaptools.cli.apps import app, convert_app
from mcaptools.cli.console import err, guarded, out
from mcaptools.cli.options import (
    Device,
    DeviceOpt,
    EngineChoice,
    EngineOpt,
    MinScoreOpt,
    ModelLayoutChoice,
    ModelLayoutOpt,
    ModelOpt,
    PersonClassOpt,
    ScoreCalibrationOpt,
    TileOpt,
    tile_config,
)
from mcaptools.names import LogEncoding
from mcaptools.units import NS_PER_MS

T = TypeVar("T")


class Lighting(str, Enum):
    day = "day"
    dusk = "dusk"
    night = "night"


class EncodingChoice(str, Enum):
    foxglove = "foxglove"
    ros2 = "ros2"


OutOpt = Annotated[Path, typer.Argument(metavar="OUT", help="Output MCAP.")]
EncodingOpt = Annotated[EncodingChoice, typer.Option(help="foxglove or ros2.")]


@app.command(help="Write a synthetic drive log with ground truth (deterministic by --seed).")
def simulate(
    output_path: OutOpt,
    seed: Annotated[int, typer.Option(help="Random seed: same seed, same bytes.")] = 0,
    frames: Annotated[int, typer.Option(help="Camera frames (and LiDAR scans).", min=1)] = 40,
    rate_hz: Annotated[
        float,
        typer.Option(
            metavar="HZ",
            help="Frames a second: 10 as KITTI's and most drive logs' sensors; 2 as nuScenes' "
            "annotated keyframes (a pedestrian moves 5x as far between frames).",
        ),
    ] = 10.0,
    lighting: Annotated[
        Lighting, typer.Option(help="day, dusk, or night (dark, noisy, lit by the headlights).")
    ] = Lighting.day,
    encoding: Annotated[
        EncodingChoice, typer.Option(help="foxglove (protobuf) or ros2 (CDR) messages.")
    ] = EncodingChoice.foxglove,
    pedestrians: Annotated[int, typer.Option(help="Pedestrians in the street.", min=0)] = 6,
    width: Annotated[
        int, typer.Option(help="Image width in pixels (default: KITTI's camera).", min=16)
    ] = 1242,
    height: Annotated[int, typer.Option(help="Image height in pixels.", min=16)] = 375,
    hfov_deg: Annotated[
        float, typer.Option(help="Horizontal field of view in degrees.", min=10.0, max=150.0)
    ] = 81.4,
    jpeg_quality: Annotated[
        int, typer.Option(help="JPEG quality of the images (1..100).", min=1, max=100)
    ] = 90,
) -> None:
    from mcaptools.sim import SimConfig, write_simulated_log

    config = guarded(
        lambda: SimConfig(
            seed=seed,
            frames=frames,
            rate_hz=rate_hz,
            lighting=lighting.value,
            encoding=encoding.value,
            pedestrians=pedestrians,
            width=width,
            height=height,
            hfov_deg=hfov_deg,
            jpeg_quality=jpeg_quality,
        )
    )
    summary = guarded(lambda: _atomic(output_path, lambda p: write_simulated_log(p, config)))
    out().print(f"wrote {output_path}: {summary}", markup=False)


@convert_app.command(
    "kitti",
    help=(
        "Convert a KITTI raw drive (image_02 + velodyne_points + calib files) or KITTI object "
        "folder (image_2, velodyne, calib, label_2: pedestrian labels become ground truth)."
    ),
)
def convert_kitti(
    source: Annotated[Path, typer.Argument(metavar="DIR", help="KITTI folder.")],
    output_path: OutOpt,
    encoding: EncodingOpt = EncodingChoice.foxglove,
) -> None:
    from mcaptools.convert.kitti import convert_kitti as convert

    _convert(convert, source, output_path, encoding)


@convert_app.command(
    "mot",
    help=(
        "Convert one MOTChallenge sequence folder (seqinfo.ini, img1/*.jpg, gt/gt.txt) into a "
        "camera-only log: JPEG images as they are, class-1 pedestrians as ground truth, "
        "distractors on .../pedestrians/truth_ignore."
    ),
)
def convert_mot(
    source: Annotated[Path, typer.Argument(metavar="DIR", help="MOTChallenge sequence folder.")],
    output_path: OutOpt,
    encoding: EncodingOpt = EncodingChoice.foxglove,
) -> None:
    from mcaptools.convert.mot import convert_mot as convert

    _convert(convert, source, output_path, encoding)


@convert_app.command(
    "nuscenes",
    help=(
        "Convert nuScenes into drive logs: six cameras (JPEG as they are, calibration), "
        "LIDAR_TOP, /tf_static base_link -> each sensor, /tf map -> base_link at every sensor "
        "stamp, and pedestrian truth per camera at each keyframe: the 3D boxes projected, with "
        "track ids; boxes with no LiDAR point on .../pedestrians/truth_ignore. DIR is the "
        "devkit layout (DIR/v1.0-*/ tables, DIR/samples, DIR/sweeps where present: sweeps "
        "whose files are absent are skipped and counted) or a folder with an mmdetection3d "
        "info file (.json). An OUT ending in .mcap is the log of one scene (--scene NAME, or "
        "tables that hold one); any other OUT is a folder (made if absent) that receives "
        "<scene-name>.mcap for each scene whose files are in DIR."
    ),
)
def convert_nuscenes(
    source: Annotated[
        Path, typer.Argument(metavar="DIR", help="nuScenes folder (holds v1.0-*) or info file.")
    ],
    output_path: Annotated[
        Path, typer.Argument(metavar="OUT", help="Output MCAP, or a folder for one per scene.")
    ],
    scene: Annotated[
        str | None,
        typer.Option(metavar="NAME", help="Convert this scene only (e.g. scene-0061)."),
    ] = None,
    encoding: EncodingOpt = EncodingChoice.foxglove,
) -> None:
    from mcaptools.convert.nuscenes import plan_nuscenes

    plan = guarded(lambda: plan_nuscenes(source, output_path, scene))
    for job in plan.jobs:
        _write_job(job.out, job.write, encoding)
    if plan.skipped:
        names = ", ".join(plan.skipped[:5]) + (", ..." if len(plan.skipped) > 5 else "")
        out().print(
            f"skipped {len(plan.skipped)} scenes whose files are not in {source}: {names}",
            markup=False,
            soft_wrap=True,
        )


def _write_job(
    output_path: Path, write: Callable[[Path, LogEncoding], object], encoding: EncodingChoice
) -> None:
    """Writes one log onto OUT atomically and says what it wrote."""
    summary = guarded(lambda: _atomic(output_path, lambda p: write(p, encoding.value)))
    out().print(f"wrote {output_path}: {summary}", markup=False, soft_wrap=True)


def _convert(
    convert: Callable[[Path, Path, str], object],
    source: Path,
    output_path: Path,
    encoding: EncodingChoice,
) -> None:
    """Runs a dataset converter onto OUT atomically and says what it wrote."""
    summary = guarded(lambda: _atomic(output_path, lambda p: convert(source, p, encoding.value)))
    out().print(f"wrote {output_path}: {summary}", markup=False)


def _atomic(out: Path, write: Callable[[Path], T]) -> T:
    """Runs a writer of a whole file on a temporary path, renamed onto `out` when done."""
    from mcaptools.io.atomic import atomic_path

    with atomic_path(out) as tmp:
        return write(tmp)


@app.command(help="Detect pedestrians in image files (for debugging and scripting).")
def detect(
    images: Annotated[list[Path], typer.Argument(metavar="IMAGE", help="Image files.")],
    detector: ModelOpt = "ssdlite",
    tile: TileOpt = "auto",
    min_score: MinScoreOpt = 0.3,
    device: DeviceOpt = Device.auto,
    engine: EngineOpt = EngineChoice.auto,
    person_class: PersonClassOpt = None,
    model_layout: ModelLayoutOpt = ModelLayoutChoice.auto,
    score_calibration: ScoreCalibrationOpt = "auto",
    as_json: Annotated[
        bool,
        typer.Option(
            "--json",
            help='Print {"IMAGE": [{"box": [x_min, y_min, x_max, y_max], "score": s}, ...]} '
            "in image pixels.",
        ),
    ] = False,
) -> None:
    import json

    from mcaptools.detect import DetectorConfig
    from mcaptools.detect.images import detect_image_files

    config = DetectorConfig(
        min_score=min_score,
        device=device.value,
        calibration=score_calibration,
        engine=engine.value,
        model_layout=model_layout.value,
    )
    found = guarded(
        lambda: detect_image_files(images, detector, config, tile_config(tile), person_class)
    )
    if as_json:
        print(json.dumps({str(path): boxes for path, boxes in found.items()}, indent=1))
        return
    for path, boxes in found.items():
        table = Table(title=f"{path}: {len(boxes)} pedestrians")
        for col in ("x_min", "y_min", "x_max", "y_max", "score"):
            table.add_column(col, justify="right")
        for b in boxes:
            table.add_row(*(f"{v:.1f}" for v in b["box"]), f"{b['score']:.3f}")
        out().print(table)


@app.command(
    help="Fit a detector's score calibration on logs with ground truth (a truth channel, as "
    "mcaptools simulate and convert write): its camera detections, with raw scores, matched "
    "to the truth at IoU 0.5; the file maps each raw score to the precision measured there. "
    "Pass it with --score-calibration, or name it MODEL.calibration.json beside the model."
)
def calibrate(
    logs: Annotated[list[Path], typer.Argument(metavar="LOG", help="Logs with truth.")],
    output_path: Annotated[
        Path, typer.Option("--out", metavar="FILE", help="The calibration file to write.")
    ],
    detector: ModelOpt = "ssdlite",
    tile: TileOpt = "auto",
    min_score: MinScoreOpt = 0.3,
    device: DeviceOpt = Device.auto,
    engine: EngineOpt = EngineChoice.auto,
    person_class: PersonClassOpt = None,
    model_layout: ModelLayoutOpt = ModelLayoutChoice.auto,
) -> None:
    from mcaptools.calibrate import calibrate_detector, require_detector
    from mcaptools.detect import DetectorConfig
    from mcaptools.fuse import FusionConfig
    from mcaptools.io.atomic import atomic_path
    from mcaptools.pipeline import PipelineConfig

    config = PipelineConfig(
        detector=detector,
        detector_config=DetectorConfig(
            min_score=min_score,
            device=device.value,
            engine=engine.value,
            model_layout=model_layout.value,
        ),
        person_class=person_class,
        fusion=FusionConfig(tile=tile_config(tile)),
    )

    guarded(lambda: require_detector(detector))  # before any file is opened

    def fit() -> None:
        with atomic_path(output_path, tuple(logs)) as tmp:  # refuses OUT = a log at once
            calibration = calibrate_detector(
                logs, config, lambda log: err().print(f"{log}: done", markup=False)
            )
            tmp.write_text(calibration.to_json())
        pairs = zip(calibration.raw, calibration.precision, strict=True)
        out().print(
            f"{output_path}: {calibration.boxes} detections, {calibration.hits} true; "
            "raw -> precision: " + ", ".join(f"{r:.2f} -> {p:.2f}" for r, p in pairs),
            markup=False,
            soft_wrap=True,
        )

    guarded(fit)


@app.command(
    help="Quantize a YOLO-family ONNX model of your own to int8 for a CPU (1.9x as fast on "
    "a 2-core AVX-512 VNNI CPU: BENCHMARKS.md), calibrated on camera images of your logs. "
    "Run OUT with --detector OUT; fit its score calibration with mcaptools calibrate "
    "(its scores are not the FP32 model's). Needs pip install 'mcaptools[quantize]'."
)
def quantize(
    model: Annotated[Path, typer.Argument(metavar="MODEL", help="YOLO ONNX export (FP32).")],
    output_path: Annotated[Path, typer.Argument(metavar="OUT", help="The int8 ONNX to write.")],
    logs: Annotated[
        list[Path],
        typer.Option(
            "--log", metavar="LOG", help="Log whose camera images calibrate it (repeatable)."
        ),
    ],
    frames: Annotated[
        int,
        typer.Option(
            metavar="N", min=1, help="Camera images, spread over the logs, each whole and in tiles."
        ),
    ] = 16,
    person_class: PersonClassOpt = None,
) -> None:
    from mcaptools.detect.quantize import quantize_model
    from mcaptools.io.atomic import atomic_path

    def write() -> int:
        with atomic_path(output_path, (model, *logs)) as tmp:  # refuses OUT = MODEL or a log
            return quantize_model(model, tmp, logs, frames, person_class)

    views = guarded(write)
    out().print(
        f"wrote {output_path}: int8, calibrated on {views} views of {len(logs)} log(s); "
        f"next: mcaptools calibrate --detector {output_path} LOGS... --out "
        f"{output_path.with_suffix('.calibration.json')}",
        markup=False,
        soft_wrap=True,
    )


@app.command(help="Topics, counts, the sensors and calibrations found, and sync statistics.")
def info(
    input_path: Annotated[Path, typer.Argument(metavar="IN", help="MCAP drive log.")],
    max_skew_ms: Annotated[
        float, typer.Option(help="Sync tolerance, as in ped-annotate.", min=0.0)
    ] = 50.0,
) -> None:
    from mcaptools.info import inspect_log
    from mcaptools.io.sync import SyncConfig

    log = guarded(
        lambda: inspect_log(input_path, SyncConfig(max_skew_ns=round(max_skew_ms * NS_PER_MS)))
    )
    survey = log.survey
    table = Table(
        title=f"{input_path} ({survey.size_bytes / 1e6:.1f} MB, "
        f"{'indexed' if survey.indexed else 'not indexed'}"
        f"{', profile ' + survey.profile if survey.profile else ''})"
    )
    for col in ("topic", "schema", "encoding", "messages", "kind"):
        table.add_column(col, justify="right" if col == "messages" else "left")
    names = {s.id: s.name for s in survey.schemas}
    for ch in survey.channels:
        table.add_row(
            ch.topic,
            names.get(ch.schema_id, "-"),
            ch.message_encoding,
            str(survey.message_counts.get(ch.id, 0)),
            ch.kind or "-",
        )
    out().print(table)
    for line in log.lines():
        out().print(line, markup=False)


class EvalChannel(str, Enum):
    detections = "detections"
    tracks = "tracks"


@app.command(
    name="eval",
    help=(
        "Compare an annotated log's detections or tracks with its ground truth "
        "(C/pedestrians/truth): TP, FP, FN, accuracy, precision, recall at IoU 0.5 (--iou), "
        "MR-FPPI and LAMR, and for tracks MOTA, IDF1 and HOTA; per camera and overall."
    ),
)
def eval_(
    input_path: Annotated[Path, typer.Argument(metavar="OUT", help="Annotated MCAP log.")],
    truth_topic: Annotated[
        str,
        typer.Option(
            metavar="SUFFIX", help="Topic suffix of the truth channels, after the camera topic."
        ),
    ] = "/pedestrians/truth",
    channel: Annotated[
        EvalChannel, typer.Option(help="Which boxes: C/pedestrians/detections or .../tracks.")
    ] = EvalChannel.detections,
    report: Annotated[
        Path | None,
        typer.Option(
            metavar="DIR",
            help="Also write DIR/metrics.json, DIR/summary.md, the MR-FPPI plot "
            "(DIR/mr_fppi.png, needs the eval extra) and example frames (DIR/frames/*.png).",
        ),
    ] = None,
    aspect_ratio: Annotated[
        float,
        typer.Option(
            metavar="RATIO",
            min=0.0,
            help="Width over height every box (truth not ignored, and detections) is "
            "standardised to before matching, its height and centre kept, as Caltech's "
            "evaluation does; 0: the boxes as given.",
        ),
    ] = 0.41,
    iou: Annotated[
        float,
        typer.Option(
            metavar="IOU",
            min=0.01,
            max=1.0,
            help="IoU a box needs with a truth box to match it (Caltech's and the paper's 0.5; "
            "0.3 forgives the loose truth of 3D boxes projected into a camera, as nuScenes').",
        ),
    ] = 0.5,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the metrics as JSON instead of a table.")
    ] = False,
) -> None:
    import json

    from mcaptools.eval.report import (
        EvalConfig,
        by_source_line,
        evaluate_log,
        misses_line,
        report_dict,
        table_rows,
        write_report,
    )

    config = EvalConfig(
        truth_suffix=truth_topic,
        channel=channel.value,
        iou_threshold=iou,
        aspect_ratio=aspect_ratio or None,
    )
    result = guarded(lambda: evaluate_log(input_path, config))
    if report is not None:
        from mcaptools.eval.plots import plot_unavailable

        out_dir = report
        guarded(lambda: write_report(result, out_dir))
        note = plot_unavailable()
        if note:
            err().print(f"note: {note}", markup=False)
    if as_json:
        print(json.dumps(report_dict(result), indent=1))
        return
    header, rows = table_rows(result)
    lighting = f", lighting {result.lighting}" if result.lighting else ""
    table = Table(title=f"{input_path}: {channel.value} against truth{lighting}")
    for i, col in enumerate(header):
        table.add_column(col, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(*row)
    out().print(table)
    out().print(f"overall {by_source_line(result.overall)}", markup=False)
    if misses := misses_line(result.overall):
        out().print(f"overall {misses}", markup=False)


class ExportFormat(str, Enum):
    mot = "mot"
    coco = "coco"
    rerun = "rerun"


class ExportChannel(str, Enum):
    tracks = "tracks"
    detections = "detections"
    truth = "truth"


@app.command(
    help=(
        "Export a boxes channel (C/pedestrians/tracks, detections or truth) of a log as "
        "MOTChallenge txt (frame,id,x,y,w,h,conf,-1,-1,-1; frames and pixels from 1; one file "
        "per camera) or COCO json (bbox [x, y, w, h] from 0; all cameras in one file); or "
        "the whole annotated log as a Rerun recording (--format rerun: images, pinholes, "
        "depth, LiDAR points, every boxes channel and the 3D cubes, on one log-time timeline; "
        "needs pip install 'mcaptools[rerun]')."
    )
)
def export(
    input_path: Annotated[Path, typer.Argument(metavar="OUT", help="Annotated MCAP log.")],
    fmt: Annotated[ExportFormat, typer.Option("--format", help="mot, coco or rerun.")],
    channel: Annotated[
        ExportChannel,
        typer.Option(help="Which boxes: tracks, detections or truth (rerun: all of them)."),
    ] = ExportChannel.tracks,
    camera: Annotated[
        list[str] | None,
        typer.Option(
            metavar="TOPIC", help="Camera image topic (repeatable). Default: every camera."
        ),
    ] = None,
    output: Annotated[
        Path | None,
        typer.Option(
            metavar="PATH",
            help="File to write (a folder for mot with several cameras). Default: beside OUT, "
            "OUT_<channel>.txt, OUT_<channel>.json, OUT_<channel>_mot/ or OUT.rrd.",
        ),
    ] = None,
) -> None:
    from mcaptools.export import export_log
    from mcaptools.export_rerun import export_rerun

    cameras = tuple(camera or ())
    if fmt == ExportFormat.rerun:
        summary: object = guarded(lambda: export_rerun(input_path, output, cameras))
    else:
        summary = guarded(lambda: export_log(input_path, fmt.value, channel.value, cameras, output))
    out().print(f"wrote {summary}", markup=False, soft_wrap=True)


@app.command(
    help="Write a Foxglove / Lichtblick layout for an annotated log: an Image panel on each "
    "camera with its pedestrians drawn, one on its depth_color, and a 3D panel with the point "
    "cloud, the transforms and the 3D cubes. Import it in the viewer (README.md)."
)
def layout(
    logs: Annotated[
        list[Path],
        typer.Argument(
            metavar="OUT",
            help="The annotated log (or the input log and its --only-annotations sidecar).",
        ),
    ],
    output: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE",
            help="The layout to write. Default: beside OUT, OUT_layout.json.",
        ),
    ] = None,
) -> None:
    from mcaptools.layout import default_output, write_layout

    path = output or default_output(logs[0])
    summary = guarded(lambda: write_layout(logs, path))
    out().print(f"wrote {path}: {summary}", markup=False, soft_wrap=True)
