"""`--detector ssdlite|PATH` -> a Detector (the models themselves are imported lazily)."""

from __future__ import annotations

from pathlib import Path

from mcaptools.detect import Detector, DetectorConfig
from mcaptools.errors import UsageError

BUNDLED = "ssdlite"
"""The detector that ships inside the package."""
ONNX_SUFFIXES = (".onnx",)
TORCHSCRIPT_SUFFIXES = (".torchscript", ".pt", ".pth")


def load_detector(spec: str, config: DetectorConfig, person_class: int | None = None) -> Detector:
    """`ssdlite` (the bundled detector), or a YOLO model file: .onnx (YOLOv5/YOLOv8, on
    onnxruntime) or .torchscript/.pt/.pth (a TorchScript export). `person_class` picks the
    person class of a YOLO model whose metadata does not name one."""
    if spec == BUNDLED:
        if person_class is not None:
            raise UsageError(
                f"--person-class {person_class}: only for --detector PATH (YOLO weights); "
                f"the bundled {BUNDLED} detector has one class, person; drop --person-class"
            )
        from mcaptools.detect.ssdlite import SSDLiteDetector

        return SSDLiteDetector(config)
    path = Path(spec)
    suffix = path.suffix.lower()
    known = ", ".join(ONNX_SUFFIXES + TORCHSCRIPT_SUFFIXES)
    if suffix not in ONNX_SUFFIXES + TORCHSCRIPT_SUFFIXES:
        raise UsageError(
            f"--detector {spec}: neither {BUNDLED!r} nor a model file ({known}); "
            f"pass {BUNDLED} or the path of a YOLO export"
        )
    if not path.is_file():
        raise UsageError(f"--detector {spec}: no such file; check the path of the model")
    from mcaptools.detect import yolo

    if suffix in ONNX_SUFFIXES:
        return yolo.load_onnx_yolo(path, config, person_class)
    return yolo.load_torchscript_yolo(path, config, person_class)
