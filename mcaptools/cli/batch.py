"""`mcaptools batch INPUTS... --out-dir DIR`: many logs through the pipeline, and its report."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from mcaptools.cli.apps import app
from mcaptools.cli.console import EXIT_FAILED, EXIT_PARTIAL, err, fail, guarded, out
from mcaptools.cli.options import QuietOpt, with_pipeline_options
from mcaptools.interrupt import stop_on_signals

if TYPE_CHECKING:
    from mcaptools.batch import BatchReport, LogResult
    from mcaptools.pipeline import PipelineConfig

BATCH = "Batch"
"""The group of batch's own options in its --help."""


@app.command(
    help="Annotate many logs, each as ped-annotate does (same options), its output of the same "
    "name in --out-dir; one whose output is up to date is skipped, so a rerun does what is left. "
    "Exit 0 all done, 3 some partly unreadable, 1 some failed or interrupted, 2 bad usage."
)
@with_pipeline_options
def batch(
    inputs: Annotated[
        list[str],
        typer.Argument(
            metavar="INPUTS",
            help="Logs, folders or quoted globs such as 'logs/**/*.mcap'.",
        ),
    ],
    out_dir: Annotated[
        Path,
        typer.Option(
            "--out-dir",
            metavar="DIR",
            rich_help_panel=BATCH,
            help="Folder of the outputs (created if missing).",
        ),
    ],
    workers: Annotated[
        int | None,
        typer.Option(
            metavar="N",
            min=1,
            rich_help_panel=BATCH,
            help="Logs at once (processes, or Ray tasks with --ray local). Default: the cores, "
            "fewer if memory is short (1 GB each with a detector).",
        ),
    ] = None,
    ray: Annotated[
        str | None,
        typer.Option(
            "--ray",
            metavar="ADDRESS",
            rich_help_panel=BATCH,
            help="Run on a Ray cluster, a task per log: its head (host:port; auto on a node; "
            "local: a private Ray); pip install 'mcaptools[cluster]'. Default: no Ray.",
        ),
    ] = None,
    force: Annotated[
        bool,
        typer.Option(
            "--force", rich_help_panel=BATCH, help="Redo logs whose output is up to date."
        ),
    ] = False,
    *,
    config: PipelineConfig,
    quiet: QuietOpt = False,
) -> None:
    from mcaptools.batch import expand_inputs, plan_jobs, run_batch

    jobs = guarded(lambda: plan_jobs(expand_inputs(inputs), out_dir))
    with (
        _batchprogress_bar(quiet, [j.input_path.name for j in jobs]) as (on_frames, on_result),
        stop_on_signals(),
    ):
        report = guarded(
            lambda: run_batch(
                jobs,
                config,
                workers=workers,
                ray_address=ray,
                force=force,
                on_frames=on_frames,
                on_result=on_result,
            )
        )
    if not quiet:
        print_batch(report, out_dir)
    for result in report.results:
        for warning in result.warnings:
            err().print(f"warning: {warning}", markup=False)
        if result.status in ("failed", "partial") or result.message:
            what = "error" if result.status == "failed" else "warning"
            where = (
                ""
                if result.message.startswith(str(result.input_path))
                else (f"{result.input_path}: ")
            )
            err().print(f"{what}: {where}{result.message}", markup=False, soft_wrap=True)
    if report.interrupted:
        fail(
            f"interrupted after {len(report.results)} of {len(jobs)} logs; no partial output "
            "was written; rerun the same command to do the rest",
            EXIT_FAILED,
        )
    if report.count("failed"):
        raise typer.Exit(EXIT_FAILED)
    if report.partial:
        raise typer.Exit(EXIT_PARTIAL)


@contextmanager
def _batchprogress_bar(
    quiet: bool, names: list[str]
) -> Iterator[tuple[Callable[[int, int, int], None], Callable[[int, LogResult], None]]]:
    """Bars over logs and each running log's frames on a terminal; else a line per log."""
    if quiet:
        yield (lambda i, d, t: None), (lambda i, r: None)
        return
    if not err().is_terminal:

        def line(index: int, result: LogResult) -> None:
            if result.status == "skipped":
                how = "up to date"
            elif result.status == "failed":
                how = f"{result.seconds:.1f} s"
            else:
                how = f"{result.frames} frames, {result.seconds:.1f} s"
            err().print(f"{result.status}: {result.input_path} ({how})", markup=False)

        yield (lambda i, d, t: None), line
        return
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=err(), transient=True) as bar:
        overall = bar.add_task("[bold]logs", total=len(names))
        running: dict[int, TaskID] = {}

        def frames(index: int, done: int, total: int) -> None:
            if index not in running:
                running[index] = bar.add_task(f"  {escape(names[index])}", total=total)
            bar.update(running[index], completed=done, total=max(total, done))

        def finished(index: int, result: LogResult) -> None:
            if index in running:
                bar.remove_task(running.pop(index))
            bar.advance(overall)

        yield frames, finished


def print_batch(report: BatchReport, out_dir: Path) -> None:
    table = Table(title=f"mcaptools batch -> {out_dir}")
    columns = ("done", "partial", "skipped", "failed", "frames", "time s", "logs/min")
    for col in columns:
        table.add_column(col, justify="right")
    worked = len(report.results) - report.count("skipped")
    per_min = 60 * worked / report.wall_s if report.wall_s > 0 else 0.0
    table.add_row(
        *(str(report.count(s)) for s in ("done", "partial", "skipped", "failed")),
        str(report.frames),
        f"{report.wall_s:.1f}",
        f"{per_min:.1f}",
    )
    out().print(table)
