"""The two command-line programs: `ped-annotate` (one command) and `mcaptools` (the toolkit)."""

from __future__ import annotations

from typing import Annotated

import typer

from mcaptools import __version__
from mcaptools.cli.console import out

annotate_app = typer.Typer(
    add_completion=False, pretty_exceptions_enable=False, rich_markup_mode=None
)
app = typer.Typer(
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    no_args_is_help=True,
    help="mcaptools: the toolkit around ped-annotate.",
)
convert_app = typer.Typer(no_args_is_help=True, help="Convert datasets into MCAP drive logs.")
app.add_typer(convert_app, name="convert")


@app.callback(invoke_without_command=True)
def _main(
    version: Annotated[bool, typer.Option("--version", help="Print the version.")] = False,
) -> None:
    if version:
        out().print(f"mcaptools {__version__}")
        raise typer.Exit(0)
