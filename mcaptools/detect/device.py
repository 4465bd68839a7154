"""`--device auto|cpu|cuda` -> a torch device (torch imported here, lazily)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from mcaptools.errors import UsageError

if TYPE_CHECKING:
    import torch

DEVICES = ("auto", "cpu", "cuda")


def resolve_device(spec: str) -> torch.device:
    """auto: CUDA when available, else CPU; cuda: fails with what to do when there is none."""
    import torch

    if spec not in DEVICES:
        raise UsageError(f"--device {spec}: use one of {', '.join(DEVICES)}")
    if spec == "cuda" and not torch.cuda.is_available():
        raise UsageError(
            "--device cuda: no CUDA device is available here; use --device cpu or auto"
        )
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(spec)


def limit_threads(threads: int) -> None:
    """Caps torch's intra-op threads (batch workers share the machine's cores)."""
    import torch

    torch.set_num_threads(max(1, threads))
