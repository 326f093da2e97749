"""The environment of ``make test-dispatch``: numpy without its AVX-512 kernels, OpenBLAS on
another core type, so that the rounding-sensitive tests run under other last bits.

    python tools/cpu_dispatch.py           print the assignments (one line, for ``env``)
    python tools/cpu_dispatch.py --check   in a process started with them: check they took
                                           effect and print what runs (exit 1 if not)

numpy: ``NPY_DISABLE_CPU_FEATURES`` lists the AVX-512 targets this numpy dispatches (names
starting with AVX512, and X86_V4, the AVX-512 level of numpy >= 2.4); their names change
between numpy versions, and numpy refuses a baseline feature at import and ignores, with an
ImportWarning, one it does not dispatch, so they are read from numpy itself.

OpenBLAS: ``OPENBLAS_CORETYPE`` (a DYNAMIC_ARCH build) is Haswell, or Sandybridge where
OpenBLAS already runs its Haswell kernels (the AVX kernels without FMA), or Prescott where
the CPU has no AVX2; not set on other architectures than x86-64.
"""

from __future__ import annotations

import os
import platform
import sys

import numpy as np
import threadpoolctl

try:  # numpy >= 2
    from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__
except ImportError:  # numpy 1.x
    from numpy.core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__


def avx512_targets() -> list[str]:
    """The AVX-512 targets numpy dispatches here (not baseline), in numpy's order."""
    return [f for f in __cpu_dispatch__ if (f.startswith("AVX512") or f == "X86_V4")
            and f not in __cpu_baseline__]


def openblas_core() -> str | None:
    """The core type OpenBLAS runs (threadpoolctl), or None without OpenBLAS."""
    for info in threadpoolctl.threadpool_info():
        if info.get("internal_api") == "openblas":
            return info.get("architecture")
    return None


def other_core(current: str | None) -> str | None:
    """The OpenBLAS core type to force: Haswell, Sandybridge where Haswell runs already,
    Prescott without AVX2; None off x86-64 or without OpenBLAS."""
    if current is None or platform.machine().lower() not in ("x86_64", "amd64"):
        return None
    if not (__cpu_features__.get("AVX2") and __cpu_features__.get("FMA3")):
        return "Prescott"
    return "Sandybridge" if current.lower() == "haswell" else "Haswell"


def assignments() -> dict[str, str]:
    """The variables of the other dispatch, computed in a process started without them."""
    out = {}
    targets = avx512_targets()
    if targets:
        out["NPY_DISABLE_CPU_FEATURES"] = ",".join(targets)
    core = other_core(openblas_core())
    if core is not None:
        out["OPENBLAS_CORETYPE"] = core
    return out


def check() -> int:
    """In a process started with :func:`assignments`: 0 and a summary when numpy runs none of
    its AVX-512 targets and OpenBLAS runs the forced core type, else 1 and what differs."""
    problems = []
    still_on = [f for f in avx512_targets() if __cpu_features__.get(f)]
    if still_on:
        problems.append(f"NPY_DISABLE_CPU_FEATURES: expected {','.join(still_on)} off, got "
                        f"{os.environ.get('NPY_DISABLE_CPU_FEATURES')!r} and numpy still runs them")
    forced = os.environ.get("OPENBLAS_CORETYPE")
    core = openblas_core()
    if other_core(core) is not None and not forced:
        problems.append("OPENBLAS_CORETYPE: expected a forced core type, got it unset")
    if forced and (core or "").lower() != forced.lower():
        problems.append(f"OPENBLAS_CORETYPE: expected OpenBLAS to run {forced}, it runs {core}")
    if problems:
        print("tools/cpu_dispatch.py --check: " + "; ".join(problems), file=sys.stderr)
        return 1
    running = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    off = os.environ.get("NPY_DISABLE_CPU_FEATURES") or "none"
    print(f"numpy {np.__version__} dispatches {' '.join(running) or 'baseline only'} (off: {off}); "
          f"OpenBLAS core {core}" + (" (forced)" if forced else ""))
    return 0


def main(argv: list[str]) -> int:
    if argv == ["--check"]:
        return check()
    if argv:
        print(f"usage: {sys.argv[0]} [--check]; got {' '.join(argv)}", file=sys.stderr)
        return 2
    print(" ".join(f"{k}={v}" for k, v in assignments().items()))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
