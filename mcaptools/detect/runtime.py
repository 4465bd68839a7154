"""Where and how a network runs: `--device`, `--engine`, and the threads it may use.

torch and onnxruntime are imported here lazily, only when a network is loaded: a run on
onnxruntime (the default on CPU) never imports torch.

Threads: a network gets as many intra-op threads as the cores this process may use (its
affinity, capped by a cgroup CPU quota), or what `limit_threads` set (a batch worker's share
of the machine: `mcaptools batch` gives each of its W workers cores // W, at least 1, for
OpenCV, torch and onnxruntime alike). onnxruntime's threads do not spin while they wait:
spinning on two cores steals the core the rest of the pipeline (decode, depth, write) runs on,
and beside another busy process it turns a wait into a fight for the cores.
"""

from __future__ import annotations

import importlib
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from mcaptools.errors import UsageError

if TYPE_CHECKING:
    import torch

DEVICES = ("auto", "cpu", "cuda")
INT8: Literal["onnxruntime-int8"] = "onnxruntime-int8"
"""The bundled detector's int8 graph on onnxruntime, CPU only: faster than FP32, at a cost in
recall (BENCHMARKS.md, "Int8"), so never what auto picks."""
ENGINES = ("auto", "torch", "onnxruntime", INT8)
"""`--engine`: auto = onnxruntime (FP32) on CPU (measured ~2x faster than eager torch there,
same boxes), torch on CUDA (onnxruntime has no measured CUDA path here); `INT8` on request."""
Engine = Literal["torch", "onnxruntime", "onnxruntime-int8"]

GRAPH_OPTIMIZATION_LEVEL = "ORT_ENABLE_ALL"
"""The onnxruntime graph optimisations a session gets (a `GraphOptimizationLevel` name): all
of them. The tests' `--code-path ort-basic` lowers it, to show the goldens hold on the
unfused kernels another machine's onnxruntime may pick."""

ONNX_ERRORS = (
    "Fail",
    "InvalidArgument",
    "InvalidGraph",
    "InvalidProtobuf",
    "NoSuchFile",
    "RuntimeException",
)
"""onnxruntime's exceptions for a model it cannot load or run (they derive from Exception)."""

_thread_limit: int | None = None
"""Set by `limit_threads` (batch workers); None: every usable core."""


def usable_cores() -> int:
    """The cores this process may use: its CPU affinity, capped by a cgroup v2 CPU quota
    (a container given 1.5 CPUs of 16 gets 2, rounded up)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    quota = cgroup_cpu_quota()
    found = cores or 1
    return max(1, min(found, math.ceil(quota))) if quota else found


def cgroup_cpu_quota(path: Path = Path("/sys/fs/cgroup/cpu.max")) -> float | None:
    """CPUs a cgroup v2 quota allows ("200000 100000" -> 2.0), None without a quota."""
    try:
        fields = path.read_text().split()
    except OSError:
        return None
    if len(fields) != 2 or fields[0] == "max":
        return None
    try:
        quota, period = float(fields[0]), float(fields[1])
    except ValueError:
        return None
    return quota / period if quota > 0 and period > 0 else None


def limit_threads(threads: int) -> None:
    """Caps the intra-op threads of the networks loaded after it (and of torch, if loaded)."""
    global _thread_limit
    _thread_limit = max(1, threads)
    torch = sys.modules.get("torch")  # only if loaded: importing it costs 1-2 s
    if torch is not None:
        torch.set_num_threads(_thread_limit)


def thread_count() -> int:
    """Intra-op threads for a network: the limit set, else every usable core."""
    return _thread_limit if _thread_limit is not None else usable_cores()


def cuda_available() -> bool:
    """Whether torch can use a CUDA device; torch is imported only where an NVIDIA driver is
    installed (a CPU machine answers without the 1-2 s torch import)."""
    if not (Path("/proc/driver/nvidia/version").exists() or Path("/dev/nvidia0").exists()):
        return False
    import torch

    return bool(torch.cuda.is_available())


def resolve_device(spec: str, engine: str = "auto") -> Literal["cpu", "cuda"]:
    """auto: CUDA when available, else CPU; cuda: fails with what to do when there is none.
    The int8 engine runs on CPU only: auto is CPU for it, cuda refused."""
    if spec not in DEVICES:
        raise UsageError(f"--device {spec}: use one of {', '.join(DEVICES)}")
    if engine == INT8 and spec == "cuda":
        raise UsageError(
            f"--engine {INT8} --device cuda: the int8 graph runs on CPU only; use --device "
            "cpu (or auto), or --engine torch (or auto) for CUDA"
        )
    if spec == "cpu" or engine == INT8:
        return "cpu"
    if cuda_available():
        return "cuda"
    if spec == "cuda":
        raise UsageError(
            "--device cuda: no CUDA device is available here; use --device cpu or auto"
        )
    return "cpu"


def torch_device(spec: str) -> torch.device:
    """`--device` as a torch device, torch's threads set to `thread_count()`."""
    import torch

    device = resolve_device(spec)
    torch.set_num_threads(thread_count())
    return torch.device(device)


def resolve_engine(spec: str, device: Literal["cpu", "cuda"]) -> Engine:
    """`--engine` for a resolved device: auto is onnxruntime on CPU (torch when onnxruntime is
    not installed), torch on CUDA; the int8 graph on CPU only (`resolve_device` with the
    engine picks CPU for it)."""
    if spec not in ENGINES:
        raise UsageError(f"--engine {spec}: use one of {', '.join(ENGINES)}")
    if spec == "torch":
        return "torch"
    if spec == INT8:
        if device == "cuda":
            raise UsageError(f"--engine {INT8}: runs on CPU only; use --device cpu")
        import_onnxruntime(f"--engine {INT8}", ", or use --engine torch")
        return INT8
    if spec == "onnxruntime":
        if device == "cuda":
            raise UsageError(
                "--engine onnxruntime --device cuda: the bundled detector runs on CUDA with "
                "torch only; use --engine torch (or auto) for CUDA, or --device cpu"
            )
        import_onnxruntime("--engine onnxruntime", ", or use --engine torch")
        return "onnxruntime"
    if device == "cuda":
        return "torch"
    try:
        importlib.import_module("onnxruntime")
    except ImportError:
        return "torch"
    return "onnxruntime"


def import_onnxruntime(what: str, otherwise: str = "") -> Any:
    """onnxruntime, imported by name: it ships no type hints, so it is used as Any. Missing
    (a broken install: it is a dependency), the error names `what` and what to do."""
    try:
        return importlib.import_module("onnxruntime")
    except ImportError as err:
        raise UsageError(
            f"{what}: needs onnxruntime, which is not installed; pip install onnxruntime "
            f"(or onnxruntime-gpu for CUDA){otherwise}"
        ) from err


def onnx_providers(device: str, available: Sequence[str], what: str) -> list[str]:
    """onnxruntime providers for `--device`: CUDA when the device is cuda and onnxruntime has
    it, else CPU."""
    if resolve_device(device) != "cuda":
        return ["CPUExecutionProvider"]
    if "CUDAExecutionProvider" in available:
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]
    if device == "cuda":
        raise UsageError(
            f"{what}: --device cuda, but this onnxruntime has no CUDA provider (it has "
            f"{', '.join(available)}); install onnxruntime-gpu or use --device cpu"
        )
    return ["CPUExecutionProvider"]


def onnx_session(
    path: Path, device: str, what: str, hint: str = ""
) -> tuple[Any, tuple[type[Exception], ...]]:
    """An onnxruntime session on `path` with this project's options (threads as
    `thread_count()`, no spinning, one inter-op thread, `GRAPH_OPTIMIZATION_LEVEL`), and the
    exception types it raises. A model it cannot load is a UsageError naming `what`, then
    `hint` (what to do)."""
    ort = import_onnxruntime(what)
    errors = tuple(getattr(ort.capi.onnxruntime_pybind11_state, name) for name in ONNX_ERRORS)
    options = ort.SessionOptions()
    options.intra_op_num_threads = thread_count()
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = getattr(ort.GraphOptimizationLevel, GRAPH_OPTIMIZATION_LEVEL)
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    options.add_session_config_entry("session.inter_op.allow_spinning", "0")
    providers = onnx_providers(device, ort.get_available_providers(), what)
    try:
        session = ort.InferenceSession(str(path), options, providers=providers)
    except errors as err:
        raise UsageError(
            f"{what}: onnxruntime cannot load it ({str(err).splitlines()[0][:160]}){hint}"
        ) from err
    return session, errors


class OnnxEngine:
    """A network on onnxruntime: `run(batch)` -> its outputs as float32 arrays."""

    def __init__(self, path: Path, device: str, what: str) -> None:
        self.session, self.errors = onnx_session(path, device, what)
        self.what = what
        self.input_name: str = self.session.get_inputs()[0].name

    def run(self, batch: np.ndarray) -> list[np.ndarray]:
        try:
            outputs = self.session.run(None, {self.input_name: batch})
        except self.errors as err:
            raise UsageError(
                f"{self.what}: onnxruntime failed on a {list(batch.shape)} input: "
                f"{str(err).splitlines()[0][:160]}"
            ) from err
        return [np.asarray(o, np.float32) for o in outputs]
