"""Experiment ``runtime_performance``: the paper's 6.3 timings beside ours.

The paper reports (6.3, 6.6): the correlation (blend weights) of a synthetic database of
1000 examples in about 0.2 ms on a single 3 GHz core (SIMD optimised), 5-10 examples "in
the order of 10 microseconds", and a whole enriched pillow frame at 14 ms (their whole
simulation, coarse solve included).

The measurements are the runtime engineer's benchmark, ``benchmarks/bench_runtime.py``,
imported and called here (not duplicated):

* ``bench_weights(sizes, full=False, rng)``: ``Enricher.weights`` for N examples
  (D_rho = 40, D_u = 36, random keys), the weights plus the run-time blend of the top-k
  stamps, the blend over all N, and for N <= 2000 ``scipy.interpolate.RBFInterpolator`` and
  scikit-learn's ``KernelRidge`` predicting the same blend (the largest difference is
  checked), each the median of repeated single calls on one BLAS thread;
* ``bench_frame(frames, rng)``: a whole ``BoundEnricher.enrich`` frame on the default
  pillow's coarse mesh (28 synthetic examples, the scene's h, stamp radius and resolution,
  a contact moving on a circle), one and two contacts, and the reference path
  (``ddenrich.descriptors`` every frame).

Our frame time is the enrichment only: the coarse simulation that the paper's 14 ms
includes is not part of it. These are measurements on the machine that ran the
experiment, not pass/fail: the report states the CPU, the BLAS library and kernel
(threadpoolctl) and the load average before and after, since a shared machine inflates
every figure.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import math
import os
import platform
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ddenrich.descriptors import DescriptorWarning

from ..scene._schema import in_range, non_empty, option
from ._figures import figure, save
from ._runner import EXPERIMENTS, Context, Result, Table

__all__ = ["RuntimeParams", "PAPER", "environment", "load_benchmark", "run"]

#: The paper's figures (seconds).
PAPER = {"weights_1000": 0.2e-3, "weights_5_10": 10e-6, "frame": 14e-3}


@dataclass(frozen=True, kw_only=True)
class RuntimeParams:
    sizes: tuple[int, ...] = option(
        (5, 10, 100, 1000, 10000), doc="numbers of examples N of the weights benchmark (5 or 10 and 1000 are "
                                       "the paper's)", check=non_empty)
    frames: int = option(300, doc="frames of the moving contact on the pillow (0: skip the frame benchmark)",
                         check=in_range(0, 100000))
    seed: int = option(20261214, doc="seed of the synthetic examples")
    benchmark: str = option("benchmarks/bench_runtime.py", doc="the benchmark script whose functions are "
                                                               "called (relative to the repository root)")
    dpi: int = option(100, doc="resolution of the figure", check=in_range(30, 300))

    def _validate(self):
        if any(n < 2 for n in self.sizes):
            yield "sizes", f"expected numbers of examples >= 2, got {list(self.sizes)}"


def environment() -> dict:
    """The machine a timing ran on: CPU model, cores, load, numpy and the BLAS libraries.

    Returns
    -------
    dict
        ``cpu``, ``cores``, ``machine``, ``python``, ``numpy``, ``load_average`` (1 min),
        ``blas`` (list of dicts from threadpoolctl: ``internal_api``, ``version``,
        ``architecture`` (the kernel), ``num_threads``, ``library``), and the
        ``OPENBLAS_CORETYPE`` / ``OPENBLAS_NUM_THREADS`` / ``OMP_NUM_THREADS`` variables.
    """
    import threadpoolctl

    cpu = "unknown"
    mhz = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and cpu == "unknown":
                cpu = line.split(":", 1)[1].strip()
            elif line.startswith("cpu MHz") and mhz is None:
                mhz = float(line.split(":", 1)[1])
    except (OSError, ValueError):
        pass
    blas = [{"internal_api": lib.get("internal_api"), "version": lib.get("version"),
             "architecture": lib.get("architecture"), "num_threads": lib.get("num_threads"),
             "library": Path(lib.get("filepath", "")).name}
            for lib in threadpoolctl.threadpool_info()]
    return {
        "cpu": cpu, "cpu_mhz": mhz, "cores": os.cpu_count(), "machine": platform.machine(),
        "python": platform.python_version(), "numpy": np.__version__, "load_average": os.getloadavg()[0],
        "blas": blas,
        "env": {v: os.environ.get(v, "") for v in ("OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS",
                                                   "OMP_NUM_THREADS")},
    }


def _repository_root() -> Path:
    return Path(__file__).resolve().parents[2]  # acquisition/experiments/<this file>


def load_benchmark(path: str = "benchmarks/bench_runtime.py"):
    """Import the runtime benchmark script as a module.

    Parameters
    ----------
    path : str
        Relative to the repository root (the folder above ``acquisition/``), or absolute.

    Returns
    -------
    module
        With ``bench_weights(sizes, full, rng) -> dict`` and ``bench_frame(frames, rng) -> dict``.

    Raises
    ------
    FileNotFoundError
        The script is not there (an installed, not a checked-out, ddenrich).
    AttributeError
        It lacks those functions.
    """
    p = Path(path)
    if not p.is_absolute():
        p = _repository_root() / p
    if not p.is_file():
        raise FileNotFoundError(f"benchmark: the runtime benchmark {str(p)!r} does not exist; run this "
                                "experiment from a checkout of the ddenrich repository")
    spec = importlib.util.spec_from_file_location("ddenrich_bench_runtime", p)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    for name in ("bench_weights", "bench_frame"):
        if not callable(getattr(mod, name, None)):
            raise AttributeError(f"benchmark: {str(p)!r} has no function {name}(); this experiment calls it")
    return mod


def _us(t) -> str:
    return f"{1e6 * t:.1f} us" if t is not None and math.isfinite(t) else "-"


def _x(r) -> str:
    """A ratio: two significant digits below 10, none above."""
    return f"{r:.2g}x" if r < 10 else f"{r:.0f}x"


def _ms(t) -> str:
    return f"{1e3 * t:.3f} ms" if t is not None and math.isfinite(t) else "-"


@EXPERIMENTS.register("runtime_performance", RuntimeParams,
                      doc="6.3: blend-weight and whole-frame timings beside the paper's "
                          "(benchmarks/bench_runtime.py)")
def run(params: RuntimeParams, ctx: Context) -> Result:
    """Run the benchmark's functions, tabulate them beside the paper's figures."""
    bench = load_benchmark(params.benchmark)
    rng = np.random.default_rng(params.seed)
    env = environment()
    ctx.log(f"cpu {env['cpu']} ({env['cores']} cores), load average {env['load_average']:.2f}; BLAS "
            + ", ".join(f"{b['internal_api']} {b['version']} {b['architecture']}" for b in env["blas"]))
    out = io.StringIO()
    with contextlib.redirect_stdout(out), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DescriptorWarning)
        weights = bench.bench_weights(list(params.sizes), False, rng)
        frame = bench.bench_frame(params.frames, rng) if params.frames > 0 else None
    kinds: dict = {}
    for w in caught:
        if issubclass(w.category, DescriptorWarning):
            kinds[w.category.__name__] = kinds.get(w.category.__name__, 0) + 1
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    load_after = os.getloadavg()[0]
    text = out.getvalue()
    ctx.log(text.rstrip())
    ctx.path("benchmark.txt").write_text(text)

    sizes = sorted(weights)
    small = [n for n in sizes if n <= 10]
    metrics: dict = {"cpu": env["cpu"], "cpu_mhz": env["cpu_mhz"] or 0.0, "cores": env["cores"],
                     "blas": "; ".join(f"{b['internal_api']} {b['version']} kernel {b['architecture']}"
                                       for b in env["blas"]) or "none found",
                     "load_average_before": env["load_average"], "load_average_after": load_after}
    for n in sizes:
        metrics[f"weights_N{n}_us"] = 1e6 * weights[n]["weights"]
        metrics[f"weights_topk_N{n}_us"] = 1e6 * weights[n]["topk"]
    rows = []
    if 1000 in weights:
        w = weights[1000]
        rows.append(["weights of 1000 examples", "0.2 ms", _us(w["weights"]),
                     _x(PAPER["weights_1000"] / w["weights"])])
        rows.append(["weights + top-k blend, 1000 examples", "-", _us(w["topk"]), ""])
        if math.isfinite(w.get("rbf", float("nan"))):
            rows.append(["scipy RBFInterpolator, 1000 examples (same blend)", "-", _us(w["rbf"]),
                         f"ours {_x(w['rbf'] / w['weights'])} faster"])
            rows.append(["scikit-learn KernelRidge, 1000 examples (same blend)", "-", _us(w["kr"]),
                         f"ours {_x(w['kr'] / w['weights'])} faster"])
    for n in small:
        w = weights[n]
        rows.append([f"weights of {n} examples", "~10 us (5-10 examples)", _us(w["weights"]),
                     _x(PAPER["weights_5_10"] / w["weights"])])
        rows.append([f"weights + top-k blend, {n} examples", "~10 us (5-10 examples)", _us(w["topk"]),
                     _x(PAPER["weights_5_10"] / w["topk"])])
    if frame is not None:
        rows.append(["whole enriched pillow frame, one contact", "14 ms (incl. the coarse simulation)",
                     _ms(frame["frame"]), _x(PAPER["frame"] / frame["frame"])])
        rows.append(["whole enriched pillow frame, two contacts", "-", _ms(frame["two"]), ""])
        rows.append(["pillow frame, reference path (descriptors package every frame)", "-",
                     _ms(frame["reference"]), ""])
        metrics["frame_ms"] = 1e3 * frame["frame"]
        metrics["frame_two_contacts_ms"] = 1e3 * frame["two"]
        metrics["frame_reference_ms"] = 1e3 * frame["reference"]
    if 1000 in weights:
        metrics["paper_over_ours_weights_1000"] = PAPER["weights_1000"] / weights[1000]["weights"]
    if frame is not None:
        metrics["paper_over_ours_frame"] = PAPER["frame"] / frame["frame"]

    all_rows = [[n, _us(weights[n]["weights"]), _us(weights[n]["topk"]), _us(weights[n]["all"]),
                 _us(weights[n].get("rbf")), _us(weights[n].get("kr")),
                 f"{weights[n]['diff']:.1e}" if math.isfinite(weights[n].get("diff", float("nan"))) else "-"]
                for n in sizes]
    blas = "; ".join(f"{b['internal_api']} {b['version']} (kernel {b['architecture']}, {b['library']})"
                     for b in env["blas"]) or "none found"
    tables = {
        "paper_vs_ours": Table(["figure", "paper (one 3 GHz core, SIMD)", "ours", "paper / ours"], rows,
                               caption=f"Median of single calls on one BLAS thread. CPU: {env['cpu']} "
                                       f"({env['cores']} cores"
                                       + (f", {env['cpu_mhz']:.0f} MHz" if env["cpu_mhz"] else "")
                                       + f"); BLAS: {blas}; load average "
                                       f"{env['load_average']:.2f} before, {load_after:.2f} after."),
        "weights_by_n": Table(["N", "weights", "weights + top-k blend", "blend over all N", "RBFInterpolator",
                               "KernelRidge", "max |difference|"], all_rows,
                              caption="Enricher.weights against N (D_rho = 40, D_u = 36, 16 x 16 x 3 "
                                      "stamps), and the same blend by scipy / scikit-learn (N <= 2000)."),
    }
    fig = _runtime_figure(ctx.path("runtime.png"), weights, frame, env, params.dpi)
    metrics["descriptor_warnings"] = ", ".join(f"{k} x{v}" for k, v in kinds.items()) or "none"
    return Result(metrics=metrics, tables=tables, figures={"runtime": fig},
                  summary=_summary(weights, frame, env, load_after, text, kinds))


def _runtime_figure(path, weights, frame, env, dpi) -> Path:
    fig = figure(10.0, 3.8, dpi)
    ax = fig.add_subplot(1, 2, 1)
    ns = np.array(sorted(weights))
    for key, label, style in (("weights", "ours: weights", "o-"), ("topk", "ours: weights + top-k blend",
                                                                   "s-"),
                              ("all", "ours: blend over all N", "^-"),
                              ("rbf", "scipy RBFInterpolator", "x--"), ("kr", "sklearn KernelRidge", "d--")):
        t = np.array([weights[n].get(key, float("nan")) for n in ns])
        ok = np.isfinite(t)
        if ok.any():
            ax.loglog(ns[ok], 1e6 * t[ok], style, ms=4, label=label)
    ax.loglog([1000], [200.0], "r*", ms=12, label="paper: 1000 examples, 0.2 ms")
    ax.loglog([5, 10], [10.0, 10.0], "r-", lw=4, alpha=0.6, label="paper: 5-10 examples, ~10 us")
    ax.set_xlabel("examples N")
    ax.set_ylabel("time per query [us]")
    ax.set_title("blend weights, one query, one BLAS thread", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax2 = fig.add_subplot(1, 2, 2)
    if frame is not None:
        names = ["paper\n(incl. simulation)", "ours: one\ncontact", "ours: two\ncontacts",
                 "ours: reference\npath"]
        vals = [14.0, 1e3 * frame["frame"], 1e3 * frame["two"], 1e3 * frame["reference"]]
        bars = ax2.bar(names, vals, color=["tab:red", "tab:blue", "tab:blue", "tab:gray"])
        for b, v in zip(bars, vals):
            ax2.text(b.get_x() + b.get_width() / 2, v, f"{v:.2f} ms", ha="center", va="bottom", fontsize=8)
        ax2.set_yscale("log")
        ax2.set_ylabel("ms per frame")
        ax2.set_title("a whole enriched pillow frame", fontsize=9)
    else:
        ax2.set_axis_off()
    fig.suptitle(f"{env['cpu']}, load average {env['load_average']:.1f} on {env['cores']} cores", fontsize=9)
    return save(fig, path)


def _summary(weights, frame, env, load_after, text, kinds) -> str:
    parts = []
    if 1000 in weights:
        w = weights[1000]["weights"]
        parts.append(f"the weights of 1000 examples take {_us(w)} (paper 0.2 ms: "
                     f"{_x(PAPER['weights_1000'] / w)} faster)")
    for n in (n for n in sorted(weights) if n <= 10):
        parts.append(f"{n} examples {_us(weights[n]['weights'])} ({_us(weights[n]['topk'])} with the top-k "
                     "blend; paper ~10 us)")
    if frame is not None:
        parts.append(f"a whole enriched pillow frame {_ms(frame['frame'])} (paper 14 ms including its coarse "
                     f"simulation, which ours excludes)")
    contended = max(env["load_average"], load_after) > 0.8 * (env["cores"] or 1)
    head = ("Measured on "
            + f"{env['cpu']} ({env['cores']} cores, load average {env['load_average']:.2f} before and "
            f"{load_after:.2f} after"
            + ("; **contended**: other work shared the cores, so every figure is an upper "
                                         "bound" if contended else "") + "): " + "; ".join(parts) + ".")
    if kinds:
        head += (" Descriptor warnings raised during the benchmark (the pillow scene's window h is at its "
                 "coarse point spacing, see the segmentation experiment): "
                 + ", ".join(f"{k} x{v}" for k, v in kinds.items()) + ".")
    return (head + "\n\nThe benchmark's own output (`benchmarks/bench_runtime.py`, "
            "called by this experiment):\n\n```\n" + text.strip() + "\n```\n")

