"""numpy's SIMD dispatch targets to turn off, so one machine runs another CPU's code paths.

    python -m tests.support.cpu_features no-avx512   # prints e.g. "X86_V4 AVX512_ICL"
    python -m tests.support.cpu_features no-avx2     # prints e.g. "X86_V3 X86_V4 AVX512_ICL"

What it prints is the value of NPY_DISABLE_CPU_FEATURES for that pass (`.ci/run`): the
dispatch targets this numpy was built with that this CPU has, at the level named and above.
Nothing (and exit 0) when the CPU has none of them: that pass would run the default path.
numpy refuses to disable a target the CPU lacks, hence "that this CPU has".
"""

from __future__ import annotations

import sys
from typing import Any

AVX512 = ("X86_V4", "AVX512")
"""Dispatch targets of AVX-512 CPUs: numpy 2's X86_V4 and AVX512_* (SKX, ICL, SPR, ...)."""
AVX2 = ("X86_V3", "AVX2", "FMA3", "HASWELL")
"""Those of AVX2 CPUs: numpy 2's X86_V3, older numpy's AVX2 and FMA3."""
LEVELS = {"no-avx512": AVX512, "no-avx2": AVX512 + AVX2}


def disabled_targets(level: str) -> list[str]:
    """The dispatch targets to disable for `level` (a key of LEVELS), in numpy's order."""
    return [t for t in active_targets() if t.startswith(LEVELS[level])]


def _umath() -> Any:
    try:
        from numpy._core import _multiarray_umath
    except ImportError:  # numpy 1
        from numpy.core import _multiarray_umath  # type: ignore[no-redef]
    return _multiarray_umath


def active_targets() -> list[str]:
    """The dispatch targets numpy runs on in this process (after NPY_DISABLE_CPU_FEATURES)."""
    umath = _umath()
    return [t for t in umath.__cpu_dispatch__ if umath.__cpu_features__.get(t)]


def main(argv: list[str]) -> int:
    if len(argv) != 1 or argv[0] not in LEVELS:
        print(f"usage: python -m tests.support.cpu_features {'|'.join(LEVELS)}", file=sys.stderr)
        return 2
    print(" ".join(disabled_targets(argv[0])))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
