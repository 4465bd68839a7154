"""The two command-line programs: `ped-annotate` (one command) and `mcaptools` (the toolkit).

Their help is plain text (no markup, no boxes: it reads the same in a pipe), its options in
the groups their `rich_help_panel` names, in the order the command declares them."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any

import typer
from typer.core import TyperCommand
from typer.models import CommandFunctionType

from mcaptools import __version__
from mcaptools.cli.console import out

HELP_WIDTH = 100
"""The widest a help text is laid out (narrower on a narrower terminal)."""
OPTION_COLUMN = 24
"""The widest an option's name and value take; a longer one has its help on the next line."""
OPTIONS_GROUP = "Options"
"""The group of the options that name none."""


class GroupedCommand(TyperCommand):
    """A command whose help lists its options by group (`rich_help_panel`), each group where
    its first option is declared, their help in one column; --help closes the last group."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs["context_settings"] = {
            "max_content_width": HELP_WIDTH,
            **(kwargs.get("context_settings") or {}),
        }
        super().__init__(*args, **kwargs)

    # click's Context and HelpFormatter (typer vendors its own click in newer versions)
    def format_options(self, ctx: Any, formatter: Any) -> None:
        arguments: list[tuple[str, str]] = []
        groups: dict[str, list[tuple[str, str]]] = {}
        help_record = None
        for param in self.get_params(ctx):
            record = param.get_help_record(ctx)
            if record is None:
                continue
            if param.param_type_name == "argument":
                arguments.append(record)
            elif param.name == "help" and "--help" in getattr(param, "opts", ()):
                help_record = record
            else:
                group = getattr(param, "rich_help_panel", None) or OPTIONS_GROUP
                groups.setdefault(group, []).append(record)
        if help_record is not None:
            last = next(reversed(groups)) if groups else OPTIONS_GROUP
            groups.setdefault(last, []).append(help_record)
        sections = [("Arguments", arguments), *groups.items()]
        # every group's help in one column: the names padded to the widest that fits
        width = min(max(len(name) for _, rows in sections for name, _ in rows), OPTION_COLUMN)
        for title, rows in sections:
            if rows:
                with formatter.section(title):
                    formatter.write_dl([(n.ljust(width), text) for n, text in rows], col_max=width)


class Programme(typer.Typer):
    """A typer app whose commands list their options by group (`GroupedCommand`)."""

    def command(
        self, *args: Any, cls: type[TyperCommand] | None = None, **kwargs: Any
    ) -> Callable[[CommandFunctionType], CommandFunctionType]:
        return super().command(*args, cls=cls or GroupedCommand, **kwargs)


annotate_app = Programme(
    add_completion=False, pretty_exceptions_enable=False, rich_markup_mode=None
)
app = Programme(
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    no_args_is_help=True,
    help="mcaptools: the toolkit around ped-annotate.",
    context_settings={"max_content_width": HELP_WIDTH},
)
convert_app = Programme(no_args_is_help=True, help="Convert datasets into MCAP drive logs.")
app.add_typer(convert_app, name="convert")


@app.callback(invoke_without_command=True)
def _main(
    version: Annotated[bool, typer.Option("--version", help="Print the version.")] = False,
) -> None:
    if version:
        out().print(f"mcaptools {__version__}")
        raise typer.Exit(0)
