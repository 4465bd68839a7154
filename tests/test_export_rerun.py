"""`mcaptools export --format rerun`: a recording that rerun-sdk's own reader reads back,
with each camera's image, pinhole, depth and boxes, the LiDAR's points and the tracks' cubes
(rerun-sdk is the `rerun` extra; these tests skip without it)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from mcaptools.cli import app
from mcaptools.errors import UsageError
from mcaptools.export_rerun import camera_entity, export_rerun, track_labels
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.sensors import Sensors
from mcaptools.types import Boxes, BoxSource
from tests.conftest import SAMPLE_LOGS as SAMPLES
from tests.support.doubles import BlobDetector
from tests.support.logs import write_log

rerun = pytest.importorskip("rerun", reason="rerun-sdk (the rerun extra) writes .rrd files")
from rerun.chunk import RrdReader  # noqa: E402

CAMERAS = ("front", "left", "right")


def rows(path: Path) -> Counter[tuple[str, str]]:
    """(entity path, archetype) -> rows, as rerun-sdk reads the recording back."""
    out: Counter[tuple[str, str]] = Counter()
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        archetypes = set()
        for f in batch.schema:
            meta = {k.decode(): v.decode() for k, v in (f.metadata or {}).items()}
            if "rerun:archetype" in meta:
                archetypes.add(meta["rerun:archetype"].rsplit(".", 1)[-1])
        for archetype in archetypes:
            out[(chunk.entity_path, archetype)] += chunk.num_rows
    return out


@pytest.fixture(scope="module")
def three_cameras(tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("rerun")
    src = write_log(work / "in.mcap", cameras=CAMERAS, frames=6, blob=(20, 10, 36, 40))
    out = work / "out.mcap"
    annotate_log(src, out, PipelineConfig(), detector=BlobDetector())
    return out


def test_a_three_camera_log_has_every_kind_of_row(three_cameras: Path, tmp_path: Path) -> None:
    rrd = tmp_path / "x.rrd"
    summary = export_rerun(three_cameras, rrd)
    got = rows(rrd)
    assert summary.cameras == tuple(f"/camera/{c}/image" for c in CAMERAS)
    for camera in summary.cameras:
        entity = "/" + camera_entity(camera, Sensors({camera: None}, "/lidar"))
        assert got[(entity, "Pinhole")] == got[(entity, "Transform3D")] == 7  # first scan too
        assert got[(f"{entity}/image", "EncodedImage")] == 6
        assert got[(f"{entity}/depth", "DepthImage")] == 6
        assert got[(f"{entity}/detections", "Boxes2D")] == 6
        assert got[(f"{entity}/tracks", "Boxes2D")] == 6
    assert got[("/lidar/points", "Points3D")] == 6
    assert got[("/lidar/pedestrians", "Boxes3D")] > 0
    assert summary.counts["Boxes2D"] == 2 * 6 * len(CAMERAS)


def test_the_command_exports_the_cameras_asked_for(three_cameras: Path, tmp_path: Path) -> None:
    rrd = tmp_path / "left.rrd"
    result = CliRunner().invoke(
        app,
        [
            *("export", str(three_cameras), "--format", "rerun"),
            *("--camera", "/camera/left/image", "--output", str(rrd)),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "1 camera(s) (/camera/left/image)" in result.output
    cameras = {entity for entity, _ in rows(rrd) if "/cameras/" in entity}
    assert cameras and {e.split("/cameras/")[1].split("/")[0] for e in cameras} == {
        "camera_left_image"
    }


def test_one_timeline_the_logs_own_log_time(three_cameras: Path, tmp_path: Path) -> None:
    rrd = tmp_path / "x.rrd"
    export_rerun(three_cameras, rrd)
    with three_cameras.open("rb") as f:
        scans = [
            m.log_time for _, _, m in make_reader(f).iter_messages(topics=["/lidar/top/points"])
        ]
    got = []
    for chunk in RrdReader(str(rrd)).stream():
        if chunk.is_static or chunk.entity_path == "/__properties":
            continue
        assert chunk.timeline_names == ["log_time"], chunk.entity_path
        if chunk.entity_path == "/lidar/points":
            batch = chunk.to_record_batch()
            column = batch.column(batch.schema.get_field_index("log_time"))
            got += column.cast("int64").to_pylist()
    assert sorted(got) == scans


def test_the_camera_sits_where_the_transforms_put_it(three_cameras: Path, tmp_path: Path) -> None:
    """The Transform3D logged for a camera is its pose in the LiDAR frame: in these logs both
    sit 1.8 m above base_link (no translation between them), the LiDAR with base_link's axes
    and the camera an optical frame, whose z (forward) is the LiDAR's x."""
    rrd = tmp_path / "x.rrd"
    export_rerun(three_cameras, rrd)
    entity = "/lidar/cameras/camera_front_image"
    found = {}
    for chunk in RrdReader(str(rrd)).stream():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        for f, column in zip(batch.schema, batch.columns, strict=True):
            for part in ("translation", "mat3x3"):
                if f.name.endswith(part) and part not in found:
                    value = column.to_pylist()[0]
                    found[part] = np.array(value[0] if len(value) == 1 else value, np.float64)
    assert set(found) == {"translation", "mat3x3"}
    np.testing.assert_allclose(found["translation"], [0.0, 0.0, 0.0], atol=1e-9)
    rotation = found["mat3x3"].reshape(3, 3).T  # Rerun's Mat3x3 is column-major
    np.testing.assert_allclose(rotation @ [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(rotation @ [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], atol=1e-9)


def test_the_annotated_sample_exports(tmp_path: Path) -> None:
    """The day sample through the real pipeline (bundled detector), then exported."""
    out = tmp_path / "day.mcap"
    annotate_log(SAMPLES / "day_foxglove.mcap", out, PipelineConfig())
    summary = export_rerun(out, None)
    assert summary.path == out.with_suffix(".rrd") and summary.path.exists()
    got = rows(summary.path)
    tracks = [n for (entity, kind), n in got.items() if entity.endswith("/tracks")]
    assert sum(tracks) == 16
    assert got[("/lidar/pedestrians", "Boxes3D")] > 0


def test_a_wrong_suffix_is_refused_before_anything_is_written(
    three_cameras: Path, tmp_path: Path
) -> None:
    with pytest.raises(UsageError, match=r"\.rrd"):
        export_rerun(three_cameras, tmp_path / "x.mcap")
    assert not (tmp_path / "x.mcap").exists()


def test_track_labels_name_id_source_and_range() -> None:
    boxes = Boxes.create(
        [[0, 0, 1, 1], [0, 0, 2, 2]],
        score=[0.9, 0.5],
        track_id=[3, 7],
        source=[BoxSource.FUSED, BoxSource.DEPTH],
        range_m=[12.34, 0.0],
    )
    assert track_labels(boxes) == ["id 3 FUSED 12.3 m", "id 7 DEPTH"]


def test_a_sidecar_is_refused_with_what_to_do(three_cameras: Path, tmp_path: Path) -> None:
    """A sidecar has the boxes and the depth images but not the cameras they are drawn on."""
    from mcaptools.errors import InputError

    src = write_log(tmp_path / "in.mcap", cameras=CAMERAS, blob=(20, 10, 36, 40))
    side = tmp_path / "side.mcap"
    annotate_log(src, side, PipelineConfig(only_annotations=True), detector=BlobDetector())
    with pytest.raises(InputError, match="sidecar"):
        export_rerun(side, tmp_path / "side.rrd")
    assert not (tmp_path / "side.rrd").exists()
