"""`mcaptools info`: a log's survey, the sensors a run would take, and how its frames pair."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mcaptools.errors import InputError, UsageError
from mcaptools.io.read import LogReader, LogSurvey, RawMessage
from mcaptools.io.sync import ScanMatcher, SyncConfig, SyncedPair
from mcaptools.report import CameraStats, RunReport, damage_consequence, lost_summary, record_losses
from mcaptools.sensors import Sensors, select_sensors
from mcaptools.types import CameraFrame, ImageHeader, LidarScan
from mcaptools.units import NS_PER_MS

Frame = CameraFrame | ImageHeader


@dataclass
class LogInfo:
    """What `mcaptools info` shows: the survey, the sensors found, and sync statistics."""

    survey: LogSurvey
    sensors: Sensors | None
    problem: str | None
    cameras: dict[str, CameraStats] = field(default_factory=dict)
    scans: int = 0
    damage: list[str] = field(default_factory=list)
    """What of the file could not be read (`RunReport.lost` phrases)."""

    def lines(self) -> list[str]:
        out = [f"damaged: {what}" for what in self.damage]
        for topic, calib in sorted(self.survey.calibrations.items()):
            fx, fy, cx, cy = calib.K[0, 0], calib.K[1, 1], calib.K[0, 2], calib.K[1, 2]
            out.append(
                f"calibration {topic}: frame {calib.frame_id}, {calib.width}x"
                f"{calib.height}, fx {fx:.1f} fy {fy:.1f} cx {cx:.1f} cy {cy:.1f}"
            )
        for t in self.survey.transforms:
            kind = "static" if t.static else "dynamic"
            xyz = ", ".join(f"{v:.3f}" for v in t.translation)
            out.append(f"transform {t.parent_frame} -> {t.child_frame} ({kind}): t = [{xyz}] m")
        if self.sensors is None:
            out.append(f"sensors: {self.problem}")
            return out
        lidar = self.sensors.lidar
        out.append(f"LiDAR {lidar}: {self.scans} scans" if lidar else "LiDAR: none (camera only)")
        for topic, stats in self.cameras.items():
            median, worst = stats.skew.median_ns, stats.skew.worst_ns
            skew = (
                f"median skew {median / NS_PER_MS:.1f} ms, worst {worst / NS_PER_MS:.1f} ms"
                if median is not None and worst is not None
                else "no pairs"
            )
            out.append(
                f"camera {topic} (calibration {self.sensors.cameras[topic] or 'none'}): "
                f"{stats.frames} frames, {stats.paired} paired, {stats.unpaired} "
                f"unpaired; {skew}"
            )
        return out


def inspect_log(in_path: Path, sync: SyncConfig) -> LogInfo:
    """Survey a log and match its camera frames to scans, without writing anything."""
    reader = LogReader(in_path)
    survey = reader.survey()
    try:
        sensors = select_sensors(survey, (), None, lidar_required=False)
    except (InputError, UsageError) as err:
        damage = reader.survey_damage
        problem = str(err).split(": ", 1)[-1]
        if damage and isinstance(err, InputError) and err.missing is not None:
            problem = damage_consequence(damage, reader.survey_stop, err)
        return LogInfo(survey, None, problem, damage=damage + _summary_note(reader))
    log = LogInfo(survey, sensors, None)
    log.cameras = {c: CameraStats() for c in sensors.cameras}
    matcher: ScanMatcher[Frame] = ScanMatcher(sync)
    for item in reader.stream():
        if not isinstance(item, RawMessage):
            continue
        channel = reader.channel(item.channel_id)
        if channel is None or not (
            channel.topic in sensors.cameras or channel.topic == sensors.lidar
        ):
            continue
        decoded = reader.decode_as(item, pixels=False)
        if isinstance(decoded, (CameraFrame, ImageHeader)):
            log.cameras[channel.topic].frames += 1
            _count_pairs(log, matcher.add_camera(decoded))
        elif isinstance(decoded, LidarScan):
            log.scans += 1
            _count_pairs(log, matcher.add_scan(decoded))
    _count_pairs(log, matcher.finish())
    lost = RunReport(in_path, in_path, sensors)  # for its phrases
    record_losses(lost, survey, reader)
    log.damage = lost.lost(processed=False) + _summary_note(reader)
    return log


def _summary_note(reader: LogReader) -> list[str]:
    return [lost_summary(reader.lost_summary)] if reader.lost_summary is not None else []


def _count_pairs(log: LogInfo, pairs: list[SyncedPair[Frame]]) -> None:
    """Counts resolved pairs as they come (holding them would hold every scan of the log)."""
    for pair in pairs:
        stats = log.cameras[pair.camera.topic]
        if pair.skew_ns is None:
            stats.unpaired += 1
        else:
            stats.paired += 1
            stats.skew.add(pair.skew_ns)
