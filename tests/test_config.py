"""Every config of a run: reachable from PipelineConfig, recorded in the output, and checked
with a usage error (exit 2) that names the field and its value."""

from __future__ import annotations

import json
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from mcaptools.depth import RangeImageConfig
from mcaptools.detect.geometric import GeometricConfig
from mcaptools.detect.tiling import TileConfig
from mcaptools.errors import UsageError
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.track.flow import FlowConfig
from mcaptools.track.position3d import PositionConfig
from mcaptools.track.tracker import TrackerConfig
from tests.support.logs import write_log

BAD = [
    (GeometricConfig, {"max_range_m": 0.0}, "GeometricConfig.max_range_m must be > 0, got 0.0"),
    (GeometricConfig, {"ground_window_cells": 4}, "ground_window_cells must be odd"),
    (GeometricConfig, {"edge_score": 1.5}, "edge_score must be in [0, 1], got 1.5"),
    (TileConfig, {"overlap": 1.0}, "TileConfig.overlap must be in [0, 1), got 1.0"),
    (TileConfig, {"tile_px": -3}, "TileConfig.tile_px must be None, 0 (auto) or > 0, got -3"),
    (RangeImageConfig, {"rows": 0}, "rows and cols must be >= 1, got 0x"),
    (FlowConfig, {"window_px": 4}, "FlowConfig.window_px must be odd and >= 3, got 4"),
    (FlowConfig, {"inner_fraction": 0.0}, "FlowConfig.inner_fraction must be in (0, 1], got 0.0"),
    (PositionConfig, {"inner_fraction": 2.0}, "inner_fraction must be in (0, 1], got 2.0"),
    (PositionConfig, {"bin_m": -1.0}, "PositionConfig.bin_m and band_m must be > 0"),
    (TrackerConfig, {"low_score": 0.9}, "low_score (0.9) <= high_score (0.5)"),
    (TrackerConfig, {"max_age_s": -1.0}, "TrackerConfig.max_age_s must be >= 0, got -1.0"),
]


@pytest.mark.parametrize(("config", "values", "message"), BAD, ids=lambda v: str(v)[:40])
def test_a_bad_value_is_a_usage_error_naming_it(
    config: type[Any], values: dict[str, Any], message: str
) -> None:
    with pytest.raises(UsageError) as raised:
        config(**values)
    assert message in str(raised.value)


def _config_classes(cls: type[Any]) -> set[str]:
    """The dataclass types a config holds, transitively, by name."""
    out = {cls.__name__}
    for f in fields(cls):
        default = f.default_factory() if callable(f.default_factory) else f.default  # type: ignore[misc]
        if is_dataclass(default):
            out |= _config_classes(type(default))
    return out


def test_every_stage_config_is_reachable_from_the_pipeline_config() -> None:
    reachable = _config_classes(PipelineConfig)
    stages = {"SyncConfig", "ReorderConfig", "DetectorConfig", "FusionConfig", "TileConfig"}
    stages |= {"GeometricConfig", "GuidedConfig", "TrackerConfig", "KalmanConfig", "FlowConfig"}
    stages |= {"PositionConfig", "VelocityConfig"}
    assert stages <= reachable, stages - reachable


def test_the_run_record_holds_every_config(tmp_path: Path) -> None:
    src = write_log(tmp_path / "in.mcap", frames=2)
    config = PipelineConfig(detector="none")
    annotate_log(src, tmp_path / "out.mcap", config)
    with (tmp_path / "out.mcap").open("rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    recorded = json.loads(meta["ped-annotate"]["config"])
    assert recorded == json.loads(json.dumps(config.to_dict()))
    assert recorded["geometric"]["max_range_m"] == GeometricConfig().max_range_m
    assert {"position", "velocity", "tracker", "flow", "fusion"} <= set(recorded)
