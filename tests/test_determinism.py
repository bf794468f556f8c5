"""The floating-point pins that make a recording replay byte for byte on another x86-64 machine."""

import os
import platform
import subprocess
import sys

import pytest

from prospect_flow._determinism import NUMPY_DISABLED, PINNED_BLAS_CORE, _has_avx2, pin_floating_point

pinned_here = platform.machine().lower() in ("x86_64", "amd64") and _has_avx2()


def _child(code: str, **env: str) -> str:
    environ = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES")}
    return subprocess.run([sys.executable, "-c", code], env={**environ, **env}, capture_output=True, text=True,
                          check=True, timeout=60).stdout.strip()


@pytest.mark.skipif(not pinned_here, reason="the pins apply to x86-64 CPUs with AVX2 + FMA")
def test_importing_prospect_flow_pins_blas_and_numpy_before_numpy_loads():
    out = _child("import os, prospect_flow, numpy; from numpy._core._multiarray_umath import __cpu_features__ as f; "
                 "print(os.environ['OPENBLAS_CORETYPE'], f.get('AVX512F'), f.get('AVX2'))")
    assert out == f"{PINNED_BLAS_CORE} False True"


def test_a_value_the_user_set_is_kept():
    env = {"OPENBLAS_CORETYPE": "Sandybridge"}
    set_now = pin_floating_point(env)
    assert env["OPENBLAS_CORETYPE"] == "Sandybridge" and "OPENBLAS_CORETYPE" not in set_now
    if pinned_here:
        assert set_now == {"NPY_DISABLE_CPU_FEATURES": NUMPY_DISABLED}
    assert _child("import os, prospect_flow; print(os.environ['OPENBLAS_CORETYPE'])",
                  OPENBLAS_CORETYPE="Sandybridge") == "Sandybridge"


def test_the_suite_itself_runs_pinned():
    """conftest imports prospect_flow before anything loads numpy; the node processes inherit it."""
    if pinned_here:
        assert os.environ.get("OPENBLAS_CORETYPE") and os.environ.get("NPY_DISABLE_CPU_FEATURES")
    else:
        assert pin_floating_point({}) == {}
