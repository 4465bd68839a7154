"""What a run found, for the summary tables, the exit code and the errors: each camera's frames
and pairs, what of the input could not be read, and the error that says so first."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from mcaptools.errors import InputError
from mcaptools.io.breaks import Break
from mcaptools.io.read import LogReader, LogSurvey, ReorderConfig
from mcaptools.sensors import Sensors
from mcaptools.stats import SkewStats
from mcaptools.types import BoxSource
from mcaptools.units import NS_PER_S


@dataclass
class CameraStats:
    frames: int = 0
    paired: int = 0
    unpaired: int = 0
    skew: SkewStats = field(default_factory=SkewStats)
    """Skews of the paired frames, in memory that does not grow with the log."""
    late: int = 0
    """Frames stamped before the camera's previous one (input out of order beyond the reorder
    window): detected, not tracked."""
    detections: dict[str, int] = field(default_factory=dict)
    """Boxes on the detections channel, by source (RGB, DEPTH, FUSED)."""
    track_frames: dict[int, int] = field(default_factory=dict)
    """Frames each confirmed track was reported in, by track id."""

    def count_detections(self, sources: Iterable[int]) -> None:
        for source in sources:
            name = BoxSource(int(source)).name
            self.detections[name] = self.detections.get(name, 0) + 1

    def count_tracks(self, track_ids: Iterable[int]) -> None:
        for track_id in track_ids:
            self.track_frames[int(track_id)] = self.track_frames.get(int(track_id), 0) + 1

    @property
    def longest_track(self) -> int:
        """Frames of the longest-reported track (0: none)."""
        return max(self.track_frames.values(), default=0)


@dataclass
class RunReport:
    """What a run did, for the summary table and the exit code."""

    input_path: Path
    output_path: Path
    sensors: Sensors
    mixed_encodings: bool = False
    """OUT is a ROS 2 bag that gained protobuf channels (`ros2 bag play` refuses those)."""
    scans: int = 0
    cameras: dict[str, CameraStats] = field(default_factory=dict)
    stage_s: dict[str, float] = field(default_factory=dict)
    decode_errors: dict[str, int] = field(default_factory=dict)
    decode_reasons: dict[str, str] = field(default_factory=dict)
    """The first decode error of each topic with errors."""
    stop: Break | None = None
    """Where the input broke off (the frames before it were processed), or None."""
    damage: list[str] = field(default_factory=list)
    """Damaged chunks and the like (`LogReader.damage`), a phrase each."""
    warnings: list[str] = field(default_factory=list)
    """What the run could not do though the input was read (no depth for a camera, ...)."""
    input_bytes: int = 0
    output_bytes: int = 0
    wall_s: float = 0.0

    @property
    def frames(self) -> int:
        return sum(c.frames for c in self.cameras.values())

    @property
    def partial(self) -> bool:
        """Part of the input was unreadable (exit 3)."""
        return self.stop is not None or bool(self.decode_errors) or bool(self.damage)

    def lost(self, processed: bool = True) -> list[str]:
        """What part of the input was unreadable, a phrase each (for the exit-3 warning;
        `processed`: say that the frames before a break were processed)."""
        out = []
        if self.stop is not None:
            done = "; the frames before the break were processed" if processed else ""
            out.append(f"{self.stop}{done}")
        out += self.damage
        if self.decode_errors:
            out.append(
                "undecodable messages skipped: "
                + ", ".join(
                    f"{n} on {t}"
                    + (f" (first: {self.decode_reasons[t]})" if t in self.decode_reasons else "")
                    for t, n in sorted(self.decode_errors.items())
                )
            )
        return out


def late_warnings(report: RunReport, reorder: ReorderConfig) -> list[str]:
    return [
        f"{report.input_path}: camera {topic}: {stats.late} of {stats.frames} frames came "
        f"stamped before the frame they follow (the log is out of order by more than the "
        f"{reorder.window_ns / NS_PER_S:g} s reorder window): detected, not tracked"
        for topic, stats in report.cameras.items()
        if stats.late
    ]


def decoder_warnings(path: Path, reader: LogReader) -> list[str]:
    """One warning per topic whose images made the decoder's C libraries print (libjpeg's
    'Corrupt JPEG data: ...'): where first, its first line, on how many images. The images
    were decoded (libjpeg fills what it could not read with grey) and processed."""
    out = []
    for topic, said in sorted(reader.decoder_said.items()):
        first = said.text.splitlines()[0]
        more = f", and on {said.count - 1} more of its images" if said.count > 1 else ""
        out.append(
            f"{path}: {topic} at log time {said.log_time_ns / NS_PER_S:.3f} s: the image "
            f"decoder said {first!r}{more}; those images were processed as decoded"
        )
    return out


def record_losses(report: RunReport, survey: LogSurvey, reader: LogReader) -> None:
    """What of the input the survey and the stream could not read, into `report`."""
    report.decode_errors = merge_counts(survey.decode_errors, reader.decode_errors)
    report.decode_reasons = {t: reader.decode_reasons[t] for t in report.decode_errors}
    report.stop = reader.stop
    report.damage = reader.damage()


def damage_first(path: Path, damage: list[str], stop: Break | None, err: InputError) -> InputError:
    """The error for an input found unusable (`err`) when part of it could not be read
    (`damage`, a phrase each; `stop`: where the read broke off, if it did): the damage first,
    since it may be why, then what that left the run without, then what to do."""
    if err.missing is None:  # not a lack that damage would explain (several LiDARs, ...)
        return InputError(f"{err}; the file is damaged too: {'; '.join(damage)}")
    return InputError(f"{path}: {'; '.join(damage)}; {damage_consequence(damage, stop, err)}")


def damage_consequence(damage: list[str], stop: Break | None, err: InputError) -> str:
    """What the damage left the run without, and what to do: 'before the break, no camera
    ...; copy it again from its source ...'."""
    where = "before the break" if stop is not None and len(damage) == 1 else "in what was read"
    if stop is not None and stop.cut_short:
        advice = "check that the copy is complete, or copy it again from its source"
    elif stop is not None:
        advice = "check that it is a drive log recorded as MCAP, or copy it again from its source"
    else:
        advice = "copy it again from its source"
    return f"{where}, {err.missing}; {advice}"


def lost_summary(stop: Break) -> str:
    return (
        f"{stop}; that is after its data section: its summary (the index) could not be "
        "used; every message was read"
    )


def merge_counts(a: dict[str, int], b: dict[str, int]) -> dict[str, int]:
    out = dict(a)
    for k, v in b.items():
        out[k] = max(out.get(k, 0), v)
    return out
