"""`ped-annotate IN OUT`: the pipeline on one log, its summary tables and its exit code."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from mcaptools.cli.apps import annotate_app
from mcaptools.cli.console import EXIT_PARTIAL, err, guarded, out, progress_bar
from mcaptools.cli.options import OUTPUT, QuietOpt, with_pipeline_options
from mcaptools.interrupt import stop_on_signals
from mcaptools.units import NS_PER_MS

if TYPE_CHECKING:
    from mcaptools.pipeline import PipelineConfig
    from mcaptools.report import RunReport


@annotate_app.command(
    help="Annotate a drive log with pedestrians: OUT is IN (MCAP: cameras, LiDAR, transforms) "
    "plus depth images, the pedestrians both sensors see, their tracks and 3D cubes (README.md, "
    "Channels written). Exit 0 done, 2 bad usage or input, 3 part of IN unreadable."
)
@with_pipeline_options
def ped_annotate(
    input_path: Annotated[Path, typer.Argument(metavar="IN", help="Input MCAP drive log.")],
    output_path: Annotated[Path, typer.Argument(metavar="OUT", help="Output MCAP (not IN).")],
    *,
    config: PipelineConfig,
    layout: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE",
            rich_help_panel=OUTPUT,
            help="Also write a Foxglove / Lichtblick layout of OUT (as mcaptools layout does).",
        ),
    ] = None,
    quiet: QuietOpt = False,
) -> None:
    from mcaptools.io.decode.native import NativeStderr
    from mcaptools.layout import check_layout_output
    from mcaptools.pipeline import annotate_log

    if layout is not None:  # before the run, which may take a while, not after it
        guarded(lambda: check_layout_output(layout, (input_path, output_path)))
    with NativeStderr(), progress_bar(quiet, "ped-annotate") as progress, stop_on_signals():
        report = guarded(lambda: annotate_log(input_path, output_path, config, progress))
    if not quiet:
        print_report(report)
        if report.mixed_encodings:
            err().print(
                f"note: {input_path} is a ROS 2 bag; {output_path} adds protobuf channels to it, "
                "which `ros2 bag play` refuses; --output-encoding ros2 keeps it one encoding",
                markup=False,
            )
    if layout is not None:
        write_layout_of(input_path, output_path, layout, config.only_annotations, quiet)
    for warning in report.warnings:
        err().print(f"warning: {warning}", markup=False)
    if report.partial:
        err().print(f"warning: {input_path}: " + "; ".join(report.lost()), markup=False)
        raise typer.Exit(EXIT_PARTIAL)


def write_layout_of(
    input_path: Path, output_path: Path, layout: Path, sidecar: bool, quiet: bool
) -> None:
    """The layout of OUT (and, for a sidecar, of IN with it, as the viewer opens them)."""
    from mcaptools.layout import write_layout

    logs = [output_path, input_path] if sidecar else [output_path]
    summary = guarded(lambda: write_layout(logs, layout, (input_path,)))
    if not quiet:
        out().print(f"wrote {layout}: {summary}", markup=False, soft_wrap=True)


def print_report(report: RunReport) -> None:
    """The run's answer first (what it found per camera), then how the sensors paired (logs
    with a LiDAR), the time per stage and the totals."""
    title = f"ped-annotate {report.input_path.name} -> {report.output_path.name}"
    found = Table(title=title)
    found.add_column("camera", no_wrap=True)
    columns = ("frames", "detections", "RGB", "DEPTH", "FUSED", "tracks", "longest track")
    for col in columns:
        found.add_column(col, justify="right")
    for topic, stats in report.cameras.items():
        by = stats.detections
        found.add_row(
            topic,
            str(stats.frames),
            str(sum(by.values())),
            *(str(by.get(source, 0)) for source in ("RGB", "DEPTH", "FUSED")),
            str(len(stats.track_frames)),
            f"{stats.longest_track} frames" if stats.track_frames else "-",
        )
    out().print(found)
    if report.sensors.lidar is not None:
        table = Table(title=f"pairing with {report.sensors.lidar}")
        table.add_column("camera", no_wrap=True)
        for col in ("frames", "paired", "unpaired", "median skew ms", "worst skew ms"):
            table.add_column(col, justify="right")
        for topic, stats in report.cameras.items():
            median_ns, worst_ns = stats.skew.median_ns, stats.skew.worst_ns
            table.add_row(
                topic,
                str(stats.frames),
                str(stats.paired),
                str(stats.unpaired),
                f"{median_ns / NS_PER_MS:.1f}" if median_ns is not None else "-",
                f"{worst_ns / NS_PER_MS:.1f}" if worst_ns is not None else "-",
            )
        out().print(table)
    stages = Table(title="time per stage")
    for col in ("stage", "seconds", "share"):
        stages.add_column(col, justify="left" if col == "stage" else "right")
    total = sum(report.stage_s.values()) or 1.0
    for name, seconds in sorted(report.stage_s.items(), key=lambda kv: -kv[1]):
        stages.add_row(name, f"{seconds:.2f}", f"{100 * seconds / total:.0f}%")
    out().print(stages)
    rate = report.frames / report.wall_s if report.wall_s > 0 else 0.0
    scans = f", {report.scans} scans of {report.sensors.lidar}" if report.sensors.lidar else ""
    out().print(
        f"{report.frames} frames{scans} in "
        f"{report.wall_s:.2f} s ({rate:.1f} frames/s); {report.input_bytes / 1e6:.1f} MB in, "
        f"{report.output_bytes / 1e6:.1f} MB out",
        markup=False,
        soft_wrap=True,
    )
