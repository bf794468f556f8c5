"""The same floating point on every x86-64 machine, so that a recording made on one replays
byte for byte on another (DESIGN.md: "a replay of a live recording reproduces the derived topics").

OpenBLAS (numpy's and scipy's) picks its kernels by CPU at load time, and numpy picks SIMD loops for
its ufuncs: a Skylake-X (AVX-512) and an AMD EPYC (AVX2) give different last bits for the same
matrix product, enough to move a plane fit by one ulp and a plan with it (measured: the committed
recordings made on one machine failed `replay --verify` on the other, and OPENBLAS_CORETYPE=Prescott
moves the object cloud itself). Both are pinned here, at the level every x86-64 machine since 2013
has (AVX2 + FMA: OpenBLAS's Haswell kernels, numpy's X86_V3 loops), before numpy is first imported.
A value the user set is kept; a CPU without AVX2 keeps its own choice (replays on it may differ in
the last bits from recordings made elsewhere).
"""

from __future__ import annotations

import os
import platform

PINNED_BLAS_CORE = "Haswell"
# numpy >= 2.4 names the AVX-512 levels X86_V4, AVX512_ICL, AVX512_SPR; numpy 2.0-2.3 the rest
NUMPY_DISABLED = ("X86_V4 AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL "
                  "AVX512_SPR")


def _has_avx2() -> bool:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return {"avx2", "fma"} <= flags
    except OSError:
        pass
    return False


def pin_floating_point(environ=os.environ) -> dict[str, str]:
    """Set the pins in `environ` (for this process before numpy loads, and every child it starts);
    what was set."""
    if platform.machine().lower() not in ("x86_64", "amd64") or not _has_avx2():
        return {}
    pins = {"OPENBLAS_CORETYPE": PINNED_BLAS_CORE, "NPY_DISABLE_CPU_FEATURES": NUMPY_DISABLED}
    return {k: environ.setdefault(k, v) for k, v in pins.items() if k not in environ}
