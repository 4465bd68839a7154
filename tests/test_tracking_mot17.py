"""Real data: ped-annotate (bundled detector, Kalman tracking, camera only) keeps identities on
converted MOT17-mini sequences.

Measured 2026-12-13 (this project's CPU machine) with the default pipeline: IDF1 0.510 on
MOT17-04 (8 frames, 42 tracks), 0.469 on MOT17-10 (5 frames, 19 tracks), 0 ID switches; over
all five sequences IDF1 0.424, MOTA 0.233, HOTA 0.383. The floors below sit under those
figures by a margin for other CPUs' float rounding; most of what the tracks miss the detector
never found (recall 0.37 on these frames, BENCHMARKS.md). The same runs are pipeline-level
golden files (tests/golden/pipeline/MOT17-*-default.json, compared as test_pipeline_golden.py
compares the sample logs'): a change in the tracker that keeps IDF1 above its floor still shows.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from mcaptools.convert.mot import convert_mot
from mcaptools.eval.mot import evaluate, pair_by_stamp
from mcaptools.pipeline import PipelineConfig, annotate_log
from tests.conftest import shared_data
from tests.support.digest import boxes_messages, compare_pipeline_outputs, pipeline_outputs
from tests.support.golden import check_golden

IDF1_FLOOR = {"MOT17-04-FRCNN": 0.45, "MOT17-10-FRCNN": 0.42}
MAX_ID_SWITCHES = 1


@pytest.mark.parametrize("sequence", sorted(IDF1_FLOOR))
def test_tracks_keep_identities_on_mot17(tmp_path: Path, sequence: str) -> None:
    log, out = tmp_path / "in.mcap", tmp_path / "out.mcap"
    convert_mot(shared_data("mot17-mini", sequence), log)
    annotate_log(log, out, PipelineConfig())
    truth = {m.stamp_ns: m.boxes for m in boxes_messages(out, "/pedestrians/truth")}
    ignore = {m.stamp_ns: m.boxes for m in boxes_messages(out, "/pedestrians/truth_ignore")}
    tracks = {m.stamp_ns: m.boxes for m in boxes_messages(out, "/pedestrians/tracks")}
    metrics = evaluate(pair_by_stamp(truth, tracks, ignore))
    assert metrics.identity.idf1 >= IDF1_FLOOR[sequence], metrics.summary()
    assert metrics.clear.id_switches <= MAX_ID_SWITCHES, metrics.summary()
    golden = f"pipeline/{sequence}-default.json"
    check_golden(golden, pipeline_outputs(out), compare_pipeline_outputs)
