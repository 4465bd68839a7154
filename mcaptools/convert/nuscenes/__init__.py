"""nuScenes -> drive logs, from either of the two forms users have it in, told apart by what
DIR holds:

- the devkit layout (`tables.py`, `devkit.py`): `DIR/v1.0-*/` JSON tables plus `samples/` (and
  `sweeps/`), as nuScenes is downloaded; DIR may also be the v1.0-* folder itself. One log per
  scene: OUT is the file when one scene is converted (`--scene NAME`, or the tables hold one),
  else a folder that receives `<scene-name>.mcap` for each scene. Scenes none of whose files
  are in the download (the trainval blobs come apart) are skipped and said.
- an mmdetection3d info file (`info.py`): a `*.json` with `data_list` in DIR (or DIR itself),
  with the files it names; OUT is the file.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mcaptools.convert import ConvertSummary, ImageFormat
from mcaptools.convert.nuscenes.common import (
    LIDAR_FRAME,
    LIDAR_TOPIC,
    camera_frame,
    camera_topic,
    stamp_ns,
)
from mcaptools.convert.nuscenes.devkit import SceneWriter
from mcaptools.convert.nuscenes.info import (
    PEDESTRIAN_LABEL,
    convert_info,
    find_info_file,
    info_files,
)
from mcaptools.convert.nuscenes.tables import Devkit, SampleData, Scene, find_tables
from mcaptools.errors import InputError, OutputError, UsageError
from mcaptools.names import LogEncoding

__all__ = [
    "LIDAR_FRAME",
    "LIDAR_TOPIC",
    "PEDESTRIAN_LABEL",
    "NuScenesJob",
    "NuScenesPlan",
    "camera_frame",
    "camera_topic",
    "convert_nuscenes",
    "find_info_file",
    "plan_nuscenes",
    "stamp_ns",
]

LOG_SUFFIX = ".mcap"
"""An OUT ending in it is a file; any other OUT is a folder of one log per scene."""
WHAT_TO_DO = "point at the folder that holds v1.0-trainval or v1.0-mini, or at the info .json"
NOT_A_LAYOUT = (
    "no v1.0-*/ folder with the nuScenes tables (scene.json, sample.json, ...) and no "
    f"mmdetection3d info file (needs exactly one info file, found none): {WHAT_TO_DO}"
)


@dataclass(frozen=True)
class NuScenesJob:
    """One log to write: `write(path, encoding)` writes it onto `path` (a temporary name
    that becomes `out`) and says what it wrote."""

    out: Path
    write: Callable[[Path, LogEncoding], ConvertSummary]


@dataclass(frozen=True)
class NuScenesPlan:
    jobs: tuple[NuScenesJob, ...]
    skipped: tuple[str, ...] = ()
    """The scenes left out because none of their files is in the download."""


def plan_nuscenes(
    src: Path, out: Path, scene: str | None = None, image_format: ImageFormat = "jpeg"
) -> NuScenesPlan:
    """What converting `src` onto `out` writes, checked before anything is: the layout, the
    scene, the files. Creates OUT as a folder when it is one (see the module docstring)."""
    tables = find_tables(src)
    if tables is None:
        return _info_plan(src, out, scene, image_format)
    devkit = Devkit(tables)
    if scene is not None:
        chosen = [devkit.scene(scene)]
        _check_files(devkit, chosen[0])
        skipped: list[Scene] = []
    else:
        scenes = devkit.scenes()
        chosen, skipped = [], []
        for s in scenes:
            (chosen if _has_files(devkit, s) else skipped).append(s)
        if not chosen:
            raise InputError(f"{devkit.root}: {_no_files(devkit, len(scenes))}")
    outs = _outputs(src, out, [s.name for s in chosen])

    def job(s: Scene, path: Path) -> NuScenesJob:
        return NuScenesJob(path, lambda p, e: SceneWriter(devkit, s, image_format).write(p, e))

    return NuScenesPlan(
        tuple(job(s, o) for s, o in zip(chosen, outs, strict=True)),
        tuple(s.name for s in skipped),
    )


def convert_nuscenes(
    src: Path | str,
    out: Path | str,
    encoding: str = "foxglove",
    *,
    image_format: ImageFormat = "jpeg",
    scene: str | None = None,
) -> ConvertSummary:
    """Converts the one scene (or info file) of `src` into the drive log `out`, or
    `out/<scene>.mcap` when `out` is a folder (not atomically: the command line does that)."""
    if encoding not in ("foxglove", "ros2"):
        raise UsageError(f"unknown encoding {encoding!r}: use foxglove or ros2")
    plan = plan_nuscenes(Path(src), Path(out), scene, image_format)
    if len(plan.jobs) != 1:
        raise UsageError(f"{src}: holds {len(plan.jobs)} scenes; choose one with scene=NAME")
    (job,) = plan.jobs
    return job.write(job.out, "ros2" if encoding == "ros2" else "foxglove")


def _info_plan(src: Path, out: Path, scene: str | None, image_format: ImageFormat) -> NuScenesPlan:
    if not src.exists():
        raise InputError(f"{src}: does not exist; {WHAT_TO_DO}")
    if src.is_dir() and not info_files(src):
        raise InputError(f"{src}: {NOT_A_LAYOUT}")
    info = find_info_file(src)
    if scene is not None:
        raise UsageError(f"{info}: an mmdetection3d info file has no scenes; drop --scene")
    return NuScenesPlan(
        (NuScenesJob(out, lambda p, e: convert_info(info, p, e, image_format=image_format)),)
    )


def _keyframes(devkit: Devkit, scene: Scene) -> list[SampleData]:
    return [d for d in devkit.sample_data(scene) if d.is_key_frame]


def _has_files(devkit: Devkit, scene: Scene) -> bool:
    """Whether any keyframe file of `scene` is in the download."""
    return any((devkit.root / d.filename).is_file() for d in _keyframes(devkit, scene))


def _check_files(devkit: Devkit, scene: Scene) -> None:
    """A scene asked for by name must be in the download (SceneWriter checks every file)."""
    keyframes = _keyframes(devkit, scene)
    if keyframes and not _has_files(devkit, scene):
        raise InputError(
            f"{devkit.root / keyframes[0].filename}: not found, nor any other of the "
            f"{len(keyframes)} keyframe files of {scene.name}: download the samples of that scene"
        )


def _no_files(devkit: Devkit, scenes: int) -> str:
    return (
        f"none of the {scenes} scenes of {devkit.tables.name} has its files under "
        f"{devkit.root}/samples: download the samples, or point at the folder that holds them"
    )


def _outputs(src: Path, out: Path, names: list[str]) -> list[Path]:
    """OUT itself for one scene when OUT is a file; OUT/<name>.mcap per scene otherwise."""
    if out.suffix.lower() == LOG_SUFFIX and not out.is_dir():
        if len(names) > 1:
            listed = ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")
            raise UsageError(
                f"{src}: holds {len(names)} scenes ({listed}): give --scene NAME, or a folder "
                f"for OUT (without {LOG_SUFFIX}) to get one log per scene"
            )
        return [out]
    if not out.parent.is_dir():
        raise OutputError(f"{out}: folder {out.parent} does not exist; create it first")
    try:
        out.mkdir(exist_ok=True)
    except OSError as err:
        raise OutputError(
            f"{out}: cannot make the folder ({err.strerror}); choose another OUT"
        ) from err
    return [out / f"{name}{LOG_SUFFIX}" for name in names]
