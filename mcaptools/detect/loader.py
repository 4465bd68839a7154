"""`--detector ssdlite|PATH` -> a Detector (the models themselves are imported lazily)."""

from __future__ import annotations

from pathlib import Path

from mcaptools.detect import Detector, DetectorConfig
from mcaptools.detect.calibration import SUFFIX, CalibratedDetector, ScoreCalibration
from mcaptools.detect.runtime import INT8
from mcaptools.errors import UsageError

BUNDLED = "ssdlite"
"""The detector that ships inside the package."""
BUNDLED_CALIBRATION = Path(__file__).parent / "weights" / f"ssdlite_person{SUFFIX}"
"""The bundled detector's score calibration (`mcaptools calibrate`, see the file's fitted_on)."""
ONNX_SUFFIXES = (".onnx",)
TORCHSCRIPT_SUFFIXES = (".torchscript", ".pt", ".pth")
MODEL_LAYOUTS = ("auto", "yolov5", "yolov8", "yolox", "rtdetr", "rfdetr")
"""`--model-layout`: auto (recognised from the graph) or a family: the YOLOs' in `yolo.py`,
the DETRs' (rtdetr: RT-DETR, D-FINE; rfdetr: RF-DETR) in `detr.py`."""


def load_detector(spec: str, config: DetectorConfig, person_class: int | None = None) -> Detector:
    """`ssdlite` (the bundled detector), or a model file: .onnx (a YOLOv5, YOLOv8, YOLOX,
    RT-DETR, D-FINE or RF-DETR export, on onnxruntime) or .torchscript/.pt/.pth (a YOLOv5 or
    YOLOv8 TorchScript export), read as `config.model_layout` says. `person_class` picks the
    person class of a model whose metadata does not name one. Its scores are calibrated as
    `config.calibration` says (`calibration_for`)."""
    calibration = calibration_for(spec, config.calibration)
    detector = _load(spec, config, person_class)
    return detector if calibration is None else CalibratedDetector(detector, calibration)


def calibration_for(spec: str, choice: str) -> ScoreCalibration | None:
    """The score calibration of detector `spec`: none; the file `choice` names; or (auto) the
    bundled one, or the `MODEL.calibration.json` beside a model file where there is one."""
    if choice == "none":
        return None
    if choice != "auto":
        return ScoreCalibration.load(Path(choice))
    path = BUNDLED_CALIBRATION if spec == BUNDLED else Path(spec).with_suffix(SUFFIX)
    return ScoreCalibration.load(path) if path.is_file() else None


def uncalibrated_warning(spec: str, choice: str) -> str | None:
    """What to tell the user whose model file runs on raw scores without asking to."""
    if choice != "auto" or not Path(spec).is_file() or calibration_for(spec, choice):
        return None
    side = Path(spec).with_suffix(SUFFIX)
    return (
        f"{spec}: raw scores (no {side.name} beside it); the tracker's score thresholds are "
        f"set for calibrated scores: mcaptools calibrate --detector {spec} LOGS... --out {side} "
        "(LOGS with ground truth, e.g. from mcaptools simulate)"
    )


def _load(spec: str, config: DetectorConfig, person_class: int | None) -> Detector:
    if config.model_layout not in MODEL_LAYOUTS:
        raise UsageError(
            f"--model-layout {config.model_layout}: use one of {', '.join(MODEL_LAYOUTS)}"
        )
    if spec == BUNDLED:
        if person_class is not None:
            raise UsageError(
                f"--person-class {person_class}: only for --detector PATH (YOLO weights); "
                f"the bundled {BUNDLED} detector has one class, person; drop --person-class"
            )
        if config.model_layout != "auto":
            raise UsageError(
                f"--model-layout {config.model_layout}: only for --detector PATH (a model "
                f"file); the bundled {BUNDLED} detector is read as it is; drop --model-layout"
            )
        from mcaptools.detect.ssdlite import SSDLiteDetector

        return SSDLiteDetector(config)
    if config.engine == INT8:
        raise UsageError(
            f"--engine {INT8}: only for the bundled detector (--detector {BUNDLED}); "
            f"--detector {spec} runs on what its format needs: drop --engine"
        )
    path = Path(spec)
    suffix = path.suffix.lower()
    known = ", ".join(ONNX_SUFFIXES + TORCHSCRIPT_SUFFIXES)
    if suffix not in ONNX_SUFFIXES + TORCHSCRIPT_SUFFIXES:
        raise UsageError(
            f"--detector {spec}: neither {BUNDLED!r} nor a model file ({known}); "
            f"pass {BUNDLED} or the path of a YOLO or DETR-family export"
        )
    if not path.is_file():
        raise UsageError(f"--detector {spec}: no such file; check the path of the model")
    from mcaptools.detect import yolo

    if suffix in ONNX_SUFFIXES:
        return _load_onnx(path, config, person_class)
    return yolo.load_torchscript_yolo(path, config, person_class)


def _load_onnx(path: Path, config: DetectorConfig, person_class: int | None) -> Detector:
    """An ONNX export: a DETR family's where its graph has one's signature (or
    `--model-layout` names one), else a YOLO's."""
    from mcaptools.detect import detr, yolo
    from mcaptools.detect.runtime import onnx_session

    opened = onnx_session(
        path, config.device, str(path), "; give a YOLO or DETR-family ONNX export"
    )
    family = detr.onnx_family(opened[0], config.model_layout, str(path))
    if family is not None:
        return detr.load_onnx_detr(path, opened, family, config, person_class)
    return yolo.load_onnx_yolo(path, config, person_class, opened)
