"""Command line: `ped-annotate` and `mcaptools`. The only package that prints or picks exit codes.

apps.py holds the two programs, options.py the options of the commands that run the pipeline
(declared once), console.py the consoles, one-line errors and exit codes, and each command
lives in the module of its job: annotate.py (ped-annotate), batch.py, tools.py (the rest).
"""

from __future__ import annotations

from mcaptools.cli.apps import annotate_app, app

# isort: off
# The command modules register their commands on import, in the order `mcaptools --help` lists.
from mcaptools.cli import annotate, tools, batch  # noqa: F401
# isort: on

__all__ = ["annotate_app", "app", "mcaptools_main", "ped_annotate_main"]


def ped_annotate_main() -> None:
    annotate_app(prog_name="ped-annotate")


def mcaptools_main() -> None:
    app(prog_name="mcaptools")
