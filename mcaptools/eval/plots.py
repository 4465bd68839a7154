"""The MR-FPPI plot as the Caltech benchmark draws it: log-log axes, FPPI 1e-2..1e0 on x,
miss rate on y, one curve per evaluated set with its LAMR in the legend.

matplotlib is the optional extra `eval` (`pip install 'mcaptools[eval]'`); it is imported
inside `plot_mr_fppi` with the non-interactive "Agg" backend, never at import time.
`plot_unavailable()` says, in one line, why no plot can be drawn (None when one can).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mcaptools.errors import OutputError, UsageError
from mcaptools.eval.mrfppi import REFERENCE_FPPI_HIGH, REFERENCE_FPPI_LOW, MrFppiCurve
from mcaptools.types import FloatArray

if TYPE_CHECKING:
    from matplotlib.axes import Axes

INSTALL_HINT = "pip install 'mcaptools[eval]'"
MISS_RATE_TICKS = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.64, 0.8, 1.0)


@dataclass(frozen=True)
class PlotConfig:
    width_in: float = 6.0
    height_in: float = 5.0
    dpi: int = 100
    miss_rate_low: float = 0.05
    """The y axis starts here (Caltech plots use 0.05); lower miss rates sit on the axis."""
    title: str = "Miss rate against false positives per image"


def plot_unavailable() -> str | None:
    """A one-line note when matplotlib is missing (no plot is drawn), else None."""
    if importlib.util.find_spec("matplotlib") is None:
        return f"no MR-FPPI plot: matplotlib is not installed ({INSTALL_HINT})"
    return None


def staircase(curve: MrFppiCurve, config: PlotConfig) -> tuple[FloatArray, FloatArray]:
    """The curve as drawn over the FPPI range [1e-2, 1e0]: miss rate 1 from the left edge
    up to the first point, then a step at each point (the miss rate holds until the next
    threshold's FPPI), out to the right edge; FPPIs left of the range sit on its left edge,
    points right of it are not drawn. Miss rates below the y axis sit on it."""
    kept = curve.fppi <= REFERENCE_FPPI_HIGH
    fppi = np.maximum(curve.fppi[kept], REFERENCE_FPPI_LOW)
    mr = curve.miss_rate[kept]
    x = np.concatenate([[REFERENCE_FPPI_LOW], fppi, [REFERENCE_FPPI_HIGH]])
    y = np.concatenate([[1.0], mr, mr[-1:] if len(mr) else [1.0]])
    return np.asarray(x, np.float64), np.maximum(np.asarray(y, np.float64), config.miss_rate_low)


def plot_mr_fppi(
    curves: Mapping[str, MrFppiCurve], path: Path, config: PlotConfig | None = None
) -> Path:
    """`path` (PNG): each curve under its name with its LAMR, e.g. {"RGB only": .., "Kalman":
    ..}. UsageError when matplotlib is missing (see `plot_unavailable`), OutputError when the
    file cannot be written."""
    config = config or PlotConfig()
    note = plot_unavailable()
    if note is not None:
        raise UsageError(note)
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    figure = Figure(figsize=(config.width_in, config.height_in), dpi=config.dpi)
    axes = figure.add_subplot()
    for name, curve in curves.items():
        x, y = staircase(curve, config)
        lamr = curve.lamr
        label = f"{100 * lamr:.1f}% {name}" if np.isfinite(lamr) else f"- {name} (no truth)"
        axes.step(x, y, where="post", label=label, linewidth=2, clip_on=False, zorder=3)
    axes.set_xscale("log")
    axes.set_yscale("log")
    axes.set_xlim(REFERENCE_FPPI_LOW, REFERENCE_FPPI_HIGH)
    axes.set_ylim(config.miss_rate_low, 1.0)
    _caltech_ticks(axes)
    axes.set_xlabel("false positives per image")
    axes.set_ylabel("miss rate")
    axes.set_title(config.title)
    axes.grid(True, which="both", alpha=0.3)
    axes.legend(loc="lower left", title="LAMR")
    figure.tight_layout()
    try:
        figure.savefig(path, format="png")
    except OSError as err:
        raise OutputError(f"{path}: cannot write the MR-FPPI plot ({err})") from err
    return path


def _caltech_ticks(axes: Axes) -> None:
    """Miss-rate ticks .05, .10, .20, ... 1 in plain numbers, as in the Caltech plots."""
    from matplotlib.ticker import FixedLocator, NullFormatter, StrMethodFormatter

    axes.yaxis.set_major_locator(FixedLocator(list(MISS_RATE_TICKS)))
    axes.yaxis.set_major_formatter(StrMethodFormatter("{x:.2f}"))
    axes.yaxis.set_minor_formatter(NullFormatter())
