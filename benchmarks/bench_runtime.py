"""Benchmarks of ddenrich.runtime's hot path (prints; never a timed test).

    python benchmarks/bench_runtime.py [--compare main] [--sizes 5 10 100 1000 10000] [--full]

Every figure is printed with the CPU model (/proc/cpuinfo) and the BLAS (threadpoolctl, and
numpy.show_config's BLAS name), all timed calls on one BLAS thread. The previous
implementation (``--compare REV``, default ``main``: that revision's runtime and descriptors
loaded from git into this process, benchmarks/_revision.py) and scipy are timed *interleaved*
with this tree, round by round, so that their ratios are measured under the same load; the
ratios are medians of the per-round ratios, the times medians over the rounds.

1. ``Enricher.weights`` (the public call, its per-call validation included) for N examples
   (D_rho = 40, D_u = 36, keys and query with the descriptors' index symmetry) against
   ``scipy.interpolate.RBFInterpolator`` (Gaussian kernel of the same width, smoothing = lambda, no
   polynomial) on the same query and data: one deformation for every example, where the kernel is exactly a
   Gaussian RBF of the site vectors, so the blend over all N equals scipy's prediction (the largest
   difference is printed). Also the weights plus the run-time top-k blend (``blend_stamp``) and the blend
   over all N (what scipy computes), and scikit-learn's ``KernelRidge`` (when installed).
   scipy at N = 10000 needs an N x N dense solve (minutes, ~2 GB): with ``--full`` only.
2. A whole single-contact ``BoundEnricher.enrich`` frame on the default scene's pillow
   (configs/pillow.toml: its gmsh coarse mesh when gmsh is installed, else a box of its size
   at its coarse size), 28 synthetic examples, the scene's window h, stamp radius and
   resolution, a contact circling the top face with a dragged dent; bind once, then frames.
   Also two simultaneous contacts, ``bind(fast=False)`` (the batch descriptor functions) and,
   with numba installed, the compiled path (``use_compiled``). The largest difference to the
   previous revision's offsets is printed (the hot path keeps its results to 1e-12).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: The targets of issue 12 (part 3), on the machine at hand.
TARGET_WEIGHTS_1000_US = 15.0
TARGET_WEIGHTS_10_US = 5.0
TARGET_FRAME_MS = 1.0
TARGET_SPEEDUP_1000 = 10.0  # against RBFInterpolator
TARGET_SPEEDUP_10 = 2.0


# -- the machine -----------------------------------------------------------------------------


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown cpu"


_BLAS = {}


def blas_name(owner: str = "numpy") -> str:
    """The BLAS a library calls (threadpoolctl: library, version, kernel): the one shipped in
    ``numpy.libs`` / ``scipy.libs`` (wheels), else the first one loaded."""
    if owner not in _BLAS:
        import threadpoolctl

        if owner == "scipy":
            import scipy.linalg  # noqa: F401  (loads scipy's BLAS)
        libs = [lib for lib in threadpoolctl.threadpool_info() if lib.get("user_api") == "blas"]
        mine = [lib for lib in libs if f"{owner}.libs" in lib.get("filepath", "")] or libs[:1]
        _BLAS[owner] = (f"{mine[0].get('internal_api')} {mine[0].get('version')} "
                        f"({mine[0].get('architecture')})"
                        if mine else "unknown BLAS")
    return _BLAS[owner]


def machine_tag() -> str:
    """What every figure is printed with."""
    return f"[{cpu_model()}, numpy BLAS {blas_name()}, 1 BLAS thread]"


def environment() -> None:
    print("environment")
    print(f"  python {platform.python_version()}, numpy {np.__version__}, {os.cpu_count()} cpus, "
          f"load average {os.getloadavg()[0]:.2f}")
    print(f"  cpu {cpu_model()}")
    try:
        build = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        print(f"  numpy BLAS (show_config): {build.get('name')} {build.get('version', '')}")
    except Exception:
        pass
    import threadpoolctl

    for lib in threadpoolctl.threadpool_info():
        print(f"  threadpoolctl: {lib.get('internal_api')} {lib.get('version')} "
              f"kernel={lib.get('architecture')} threads={lib.get('num_threads')} "
              f"({Path(lib.get('filepath', '')).name})")
    for var in ("OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
        print(f"  {var}={os.environ.get(var, '(unset)')}")


# -- interleaved timing ----------------------------------------------------------------------


def compiled(fn):
    """Mark a contender to be timed with the compiled weights on (``use_compiled(True)``
    before each of its batches, off before every other contender's)."""
    fn.compiled = True
    return fn


def _backend_for(fn) -> None:
    from ddenrich.runtime import _compiled

    if getattr(fn, "compiled", False) or _compiled.compiled_enabled():
        _compiled.use_compiled(getattr(fn, "compiled", False))


def _calls_for(fn, budget=2e-3) -> int:
    _backend_for(fn)
    for _ in range(3):
        fn()
    t0 = time.perf_counter()
    fn()
    one = max(time.perf_counter() - t0, 1e-7)
    return int(min(2000, max(1, budget / one)))


def interleaved(contenders: dict, rounds: int) -> dict:
    """Per-call seconds of each contender, timed round by round in rotating order.

    Returns ``{name: array of per-call times, one per round}``: within a round every
    contender runs a batch of calls (~2 ms) right after the others, so a ratio of two
    contenders in one round compares them under the same load.
    """
    names = list(contenders)
    calls = {n: _calls_for(contenders[n]) for n in names}
    out = {n: np.empty(rounds) for n in names}
    for r in range(rounds):
        order = names[r % len(names):] + names[:r % len(names)]
        for n in order:
            fn, c = contenders[n], calls[n]
            _backend_for(fn)
            t0 = time.perf_counter()
            for _ in range(c):
                fn()
            out[n][r] = (time.perf_counter() - t0) / c
    _backend_for(lambda: None)  # the numpy default again
    return out


def ratio(samples: dict, a: str, b: str) -> float:
    """Median over rounds of time(a) / time(b)."""
    if a not in samples or b not in samples:
        return float("nan")
    return float(np.median(samples[a] / samples[b]))


def us(t) -> str:
    return f"{1e6 * t:8.1f}us" if np.isfinite(t) else f"{'--':>10}"


# -- 1. weights ------------------------------------------------------------------------------


def symmetric_moments(rng, n, blocks) -> np.ndarray:
    """n random flat descriptor vectors with the descriptors' index symmetry: blocks (rank,
    free) symmetric in all but their first ``free`` indices (site moments: free 0; deformation
    moments: free 1), as the mean over the permutations of those indices."""
    import itertools

    parts = []
    for rank, free in blocks:
        t = rng.normal(size=(n,) + (3,) * rank)
        axes = list(range(t.ndim))
        perms = list(itertools.permutations(axes[1 + free:]))
        parts.append((sum(np.transpose(t, axes[:1 + free] + list(p))
                          for p in perms) / len(perms)).reshape(n, -1))
    return np.concatenate(parts, axis=1)


def _model(runtime, site, de, coefficients, sigma_rho, sigma_u, lam, top_k, fit, stamps=None):
    """A BlendModel of one runtime version: folded (fit) or with given coefficients."""
    N, G = coefficients.shape[:2]
    if fit:
        ex = runtime.ExampleSet.from_arrays(site, de, stamps)
        return runtime.BlendModel.fit(ex, sigma_rho, sigma_u, regularization=lam, top_k=top_k)
    keys = runtime._kernel.ExampleKeys.build(site, de, "ncc")
    return runtime.BlendModel(keys, coefficients, np.ones((N, G, G), bool), 1.0, sigma_rho, sigma_u, "rbf",
                              lam, top_k, tuple(f"ex{i}" for i in range(N)), None, 3, 2)


def bench_weights(sizes, full: bool = False, rng=None, previous=None, rounds: int = 15) -> dict:
    """Section 1. Returns ``{N: {"weights", "topk", "all", "rbf", "kr", "prev", "prev topk",
    "speedup_prev", "speedup_scipy", "speedup_scipy_all", "diff"}}`` (seconds per call; "kr":
    scikit-learn's KernelRidge when installed, else NaN)."""
    from scipy.interpolate import RBFInterpolator
    from threadpoolctl import threadpool_limits

    rng = np.random.default_rng(20261214) if rng is None else rng
    try:
        from sklearn.kernel_ridge import KernelRidge
    except ImportError:
        KernelRidge = None

    import ddenrich.runtime as runtime

    G, sigma_rho, sigma_u, lam, k = 16, 0.6, 0.4, 1e-8, 8
    with_compiled = runtime._compiled.available()
    if with_compiled:
        runtime.use_compiled(True)  # compile now, not inside a timed round
        runtime.use_compiled(False)
    print(f"\n1. Enricher.weights {machine_tag()}; scipy's BLAS {blas_name('scipy')}")
    print(f"   D_rho = 40, D_u = 36, sigma_rho = {sigma_rho}, lambda = {lam:g}, top_k = {k}, blend payload "
          f"{G}x{G}x3; median per-call time over {rounds} interleaved rounds; ratios: median of per-round "
          "ratios")
    prev_label = f"prev {previous.rev}" if previous else "prev"
    header = (f"  {'N':>6} | {'weights':>10} {prev_label:>12} {'prev/this':>9} | {'RBFInterp':>10} "
              f"{'RBF/this':>8} | {'+top-k':>10} {'prev':>10} | {'+all N':>10} {'RBF/allN':>8} | "
              f"{'max diff':>8}")
    print(header)
    print("  " + "-" * (len(header) - 2))
    results = {}
    for N in sizes:
        site = symmetric_moments(rng, N + 1, [(n, 0) for n in range(4)]) * 0.3  # rho_0..rho_3, as descriptors
        site, q_site = site[:N], site[N]
        # one deformation: a Gaussian RBF of the site
        de = np.tile(symmetric_moments(rng, 1, [(2, 1), (3, 1)]), (N, 1))
        stamps = rng.normal(size=(N, G, G, 3))
        q_def = de[0].copy()
        with_scipy = full or N <= 2000
        fit = N <= 2000  # folding 10^4 examples is an offline O(N^3) eigendecomposition
        ref = None
        if with_scipy:
            ref = RBFInterpolator(site, stamps.reshape(N, -1), kernel="gaussian",
                                  epsilon=1 / (np.sqrt(2) * sigma_rho), smoothing=lam, degree=-1)
        coeff = (ref._coeffs.reshape(N, G, G, 3) if ref is not None and not fit
                 else rng.normal(size=(N, G, G, 3)))
        model = _model(runtime, site, de, coeff, sigma_rho, sigma_u, lam, k, fit, stamps)
        everything = runtime.BlendModel(model.keys, model.coefficients, model.masks, 1.0, sigma_rho, sigma_u,
                                        "rbf", lam, None, model.example_keys, None, 3, 2)
        en = runtime.Enricher(model)
        flat_keys, flat_query = np.ascontiguousarray(np.hstack([site, de])), np.concatenate([q_site, q_def])
        contenders = {
            "this": lambda: en.weights(q_site, q_def),
            # the floor of any numpy implementation: one product of the keys, one exp, no checks
            "floor": lambda: np.exp(flat_keys.dot(flat_query)),
            "topk": lambda: model.blend_stamp(en.weights(q_site, q_def)),
            "all": lambda: everything.blend_stamp(en.weights(q_site, q_def)),
        }
        if with_compiled:
            contenders["compiled"] = compiled(lambda: en.weights(q_site, q_def))
        if previous is not None:
            pmodel = _model(previous.runtime, site, de, model.coefficients, sigma_rho, sigma_u, lam, k, False)
            pen = previous.runtime.Enricher(pmodel)
            contenders["prev"] = lambda: pen.weights(q_site, q_def)
            contenders["prev topk"] = lambda: pmodel.blend_stamp(pen.weights(q_site, q_def))
        diff = float("nan")
        if ref is not None:
            qq = q_site[None, :]
            contenders["scipy"] = lambda: ref(qq)
            ours = everything.blend_stamp(en.weights(q_site, q_def))[0].ravel()
            diff = float(np.abs(ours - ref(qq)[0]).max())
            if KernelRidge is not None:
                kr = KernelRidge(alpha=lam, kernel="rbf",
                                 gamma=1 / (2 * sigma_rho**2)).fit(site, stamps.reshape(N, -1))
                contenders["kr"] = lambda: kr.predict(qq)
                diff = max(diff, float(np.abs(ours - kr.predict(qq)[0]).max()))
        with threadpool_limits(1):
            samples = interleaved(contenders, rounds)
        med = {n: float(np.median(s)) for n, s in samples.items()}
        res = {"weights": med["this"], "floor": med["floor"], "compiled": med.get("compiled", np.nan),
               "speedup_scipy_compiled": ratio(samples, "scipy", "compiled"), "prev": med.get("prev", np.nan),
               "rbf": med.get("scipy", np.nan), "kr": med.get("kr", np.nan),
               "topk": med["topk"], "prev topk": med.get("prev topk", np.nan), "all": med["all"],
               "speedup_prev": ratio(samples, "prev", "this"), "speedup_scipy": ratio(samples, "scipy",
                                                                                      "this"),
               "speedup_scipy_all": ratio(samples, "scipy", "all"), "diff": diff}
        results[N] = res
        x = lambda v: f"{v:7.1f}x" if np.isfinite(v) else f"{'--':>8}"
        print(f"  {N:>6} | {us(res['weights'])} {us(res['prev']):>12} {x(res['speedup_prev']):>9} | "
              f"{us(res['rbf'])} {x(res['speedup_scipy'])} | {us(res['topk'])} {us(res['prev topk'])} | "
              f"{us(res['all'])} {x(res['speedup_scipy_all'])} | {diff:8.1e}")
    if with_compiled:
        print("  compiled (ddenrich.runtime.use_compiled: numba, one loop, the same checks): "
              + ", ".join(f"N = {n}: {us(r['compiled']).strip()} (RBF/compiled "
                          f"{r['speedup_scipy_compiled']:.1f}x)"
                          for n, r in results.items()))
    else:
        print("  compiled path: numba not installed (pip install ddenrich[compiled])")
    print("  numpy floor (exp(K q), one matrix-vector product of the N x 76 keys and one exp, no checks): "
          + ", ".join(f"N = {n}: {us(r['floor']).strip()}" for n, r in results.items()))
    print("  weights = Enricher.weights (per-call checks included); +top-k = weights and the run-time blend "
          "of the")
    print(f"  {k} largest (Enricher.stamp's work); +all N = the blend over every example, what "
          "RBFInterpolator computes")
    print("  (max diff: ours against scipy's and scikit-learn's KernelRidge predictions). N > 2000: scipy "
          "with --full")
    print("  only.")
    return results


# -- 2. a whole pillow frame -----------------------------------------------------------------


def _pillow_object():
    """Coarse pillow: gmsh mesh of configs/pillow.toml, else a box of its size at its coarse size."""
    from ddenrich.descriptors import boundary_surface, mesh_quadrature
    from ddenrich.descriptors.synthetic import box_tet_mesh

    sys.path.insert(0, str(ROOT))
    from ddenrich.acquisition.scene.config import load_scene

    cfg = load_scene(ROOT / "configs" / "pillow.toml")
    source = "gmsh coarse mesh of configs/pillow.toml"
    try:
        from ddenrich.acquisition.mesh import meshing
        from ddenrich.acquisition.mesh import views as mesh_views

        with tempfile.TemporaryDirectory() as d:
            m = meshing.build_coarse_mesh(cfg, out_dir=d)
            nodes, tets = mesh_views.mesh_arrays(m.data.mesh)
    except Exception as err:  # no gmsh/dolfinx here: a box of the same size
        size = np.array(cfg.object.params.size)
        div = np.maximum(1, np.round(size / cfg.mesh.coarse_size)).astype(int)
        nodes, tets = box_tet_mesh(-size / 2 * [1, 1, 0] + [0, 0, 0], size / 2 * [1, 1, 2], div)
        source = f"box {size} at coarse size {cfg.mesh.coarse_size} (gmsh unavailable: {type(err).__name__})"
    points, volumes, density = mesh_quadrature(nodes, tets)
    surf = boundary_surface(nodes, tets)
    return cfg, source, points, volumes, density, surf


def _frame_model(runtime, descriptors, X, V, surf, h, R, G, top_k, dent, acq):
    """28 examples (4 acquisition vertices x 7 loads) with one version's descriptors, folded."""
    sites, defs, stamps = [], [], []
    phi = np.linspace(-R, R, G)
    PX, PY = np.meshgrid(phi, phi, indexing="ij")
    for v in acq:
        p, n = surf.points[v], surf.normals[v]
        s = descriptors.site_descriptor(X, V, p, h)
        for depth, drag in ((0.01, (0, 0)), (0.02, (0, 0)), (0.03, (0, 0)), (0.015, (0.01, 0)),
                            (0.015, (0.02, 0)), (0.015, (0, 0.01)), (0.015, (0, 0.02))):
            m = descriptors.deformation_descriptor(X, V, dent(p, depth, h, drag), p, h)
            B = descriptors.stamping_frame(n, s, m)
            sites.append(s.in_frame(B).vector)
            defs.append(m.in_frame(B).vector)
            rr = np.sqrt(PX**2 + PY**2) / R
            st = np.zeros((G, G, 3))
            st[..., 2] = depth * 0.2 * np.cos(8 * rr) * np.clip(1 - rr, 0, None) ** 2
            stamps.append(st)
    ex = runtime.ExampleSet.from_arrays(np.array(sites), np.array(defs), np.array(stamps), stamp_radius=R,
                                        h=h)
    return runtime.BlendModel.fit(ex, 0.05, 0.3, metric="ncc+magnitude", regularization=1e-8, top_k=top_k)


def bench_frame(frames: int, rng=None, previous=None, rounds: int = 15) -> dict:
    """Section 2. Returns ``{"frame", "two", "reference", "bind"}`` (seconds; "reference": the
    ``bind(fast=False)`` path, the batch descriptor functions every frame) and, with a
    previous revision, ``"prev", "prev_two", "speedup", "speedup_two", "diff"``."""
    from threadpoolctl import threadpool_limits

    import ddenrich.descriptors as descriptors
    import ddenrich.runtime as runtime

    cfg, source, X, V, density, surf = _pillow_object()
    h, R, G = cfg.descriptors.window, cfg.stamp.radius, cfg.stamp.resolution
    top = np.flatnonzero(surf.normals[:, 2] > 0.9)
    centre = surf.points[top].mean(axis=0)
    span = surf.points[top].max(axis=0) - surf.points[top].min(axis=0)

    def dent(p, depth, width, drag):
        g = np.exp(-((X - p) ** 2).sum(1) / (2 * width**2))
        return g[:, None] * np.array([drag[0], drag[1], -depth])

    acq = top[np.argsort(((surf.points[top, :2] - centre[:2]) ** 2).sum(1))[[0, 7, 15, 30]]]
    versions = [("this", runtime, descriptors)]
    if previous is not None:
        versions.append(("prev", previous.runtime, previous.descriptors))
    bound, bind_s = {}, {}
    for label, rt, d in versions:
        en = rt.Enricher(_frame_model(rt, d, X, V, surf, h, R, G, cfg.fit.top_k, dent, acq))
        bind_s[label] = np.inf
        for _ in range(2):  # the second without the first call's imports
            t0 = time.perf_counter()
            bound[label] = en.bind(X, V, surf.points, surf.normals, surf.triangles, density=density)
            bind_s[label] = min(bind_s[label], time.perf_counter() - t0)

    t = np.linspace(0, 2 * np.pi, frames, endpoint=False)
    path = np.column_stack([centre[0] + 0.3 * span[0] * np.cos(t), centre[1] + 0.3 * span[1] * np.sin(t),
                            np.full(frames, surf.points[top, 2].max())])  # on the top face
    states = [(p, dent(p, 0.015, h, (0.005 * np.cos(a), 0.005 * np.sin(a)))) for p, a in zip(path, t)]
    pairs = [(np.stack([p, states[(i + frames // 2) % frames][0]]), u + states[(i + frames // 2) % frames][1])
             for i, (p, u) in enumerate(states)]
    this = bound["this"]
    diff, windows, touched = 0.0, [], []
    for p, u in states:
        r = this.enrich(p, u)
        if previous is not None:
            o = bound["prev"].enrich(p, u).offsets
            diff = max(diff, float(np.abs(r.offsets - o).max() / max(np.abs(o).max(), 1e-300)))
        win = this.window.row(r.contact_vertex)
        windows.append(int((((X[win] - r.contact_point) ** 2).sum(1) <= (this.cutoff * h) ** 2).sum()))
        touched.append(r.vertices.size)

    def sweep(b, which):
        def run():
            for p, u in which:
                b.enrich(p, u)
        return run

    reference = bound["this"].enricher.bind(X, V, surf.points, surf.normals, surf.triangles, density=density,
                                             fast=False)
    contenders = {"this ref": sweep(reference, states[: min(10, frames)])}
    for label, b in bound.items():
        contenders[label] = sweep(b, states[: min(40, frames)])
        contenders[label + " two"] = sweep(b, pairs[: min(20, frames)])
    if runtime._compiled.available():
        runtime.use_compiled(True)
        runtime.use_compiled(False)
        contenders["this compiled"] = compiled(sweep(this, states[: min(40, frames)]))
    with threadpool_limits(1):
        samples = interleaved(contenders, rounds)
    per = {"this": min(40, frames), "this two": min(20, frames), "prev": min(40, frames),
           "prev two": min(20, frames), "this ref": min(10, frames), "this compiled": min(40, frames)}
    med = {n: float(np.median(s)) / per[n] for n, s in samples.items()}
    print(f"\n2. a whole enrich frame on the pillow {machine_tag()}")
    print(f"  {source}: material points M = {X.shape[0]}, surface vertices S = {surf.points.shape[0]}, "
          f"triangles {surf.triangles.shape[0]}")
    print(f"  window h = {h}, cutoff 5h: {np.median(windows):.0f} window points per frame (median); stamp "
          f"{G}x{G}, R = {R}: {np.median(touched):.0f} surface vertices get offsets; N = 28 examples, rbf, "
          f"top_k = {cfg.fit.top_k}")
    print(f"  bind: this {bind_s['this']:.2f} s" + (f", prev {bind_s['prev']:.2f} s" if "prev" in bind_s
                                                    else "")
          + f"; frames: median over {rounds} interleaved rounds of {per['this']} frames (one contact) / "
            f"{per['this two']} (two contacts)")
    out = {"frame": med["this"], "two": med["this two"], "reference": med["this ref"], "bind": bind_s["this"],
           "compiled": med.get("this compiled", np.nan)}
    print(f"  this tree:        one contact {1e3 * med['this']:7.3f} ms, two contacts "
          f"{1e3 * med['this two']:7.3f} ms; bind(fast=False) (the batch descriptor functions every frame) "
          f"{1e3 * med['this ref']:.3f} ms")
    if np.isfinite(out["compiled"]):
        print("  compiled path (weights, window, nearest vertex, stamp lookup): one contact "
              f"{1e3 * out['compiled']:7.3f} ms; numpy / compiled "
              f"{ratio(samples, 'this', 'this compiled'):.2f}x")
    if previous is not None:
        out.update(prev=med["prev"], prev_two=med["prev two"], speedup=ratio(samples, "prev", "this"),
                   speedup_two=ratio(samples, "prev two", "this two"), diff=diff)
        print(f"  prev {previous.rev}: one contact {1e3 * med['prev']:7.3f} ms, two contacts "
              f"{1e3 * med['prev two']:7.3f} ms")
        print(f"  prev / this: one contact {out['speedup']:.2f}x, two contacts {out['speedup_two']:.2f}x; "
              f"max |offsets - prev offsets| / max |prev offsets| = {diff:.1e} over {frames} frames")
    return out


def _prev(speedup: float) -> str:
    return f"; prev / this = {speedup:.2f}x" if np.isfinite(speedup) else ""


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--compare", default="main", metavar="REV",
                        help="git revision timed interleaved as the previous implementation (default main; "
                             "'none': skip)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 10, 100, 1000, 10000])
    parser.add_argument("--full", action="store_true", help="also run scipy at N = 10000 (minutes, ~2 GB)")
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--rounds", type=int, default=15, help="interleaved timing rounds")
    parser.add_argument("--skip-frame", action="store_true")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(20261214)
    environment()
    previous = None
    if args.compare.lower() != "none":
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from _revision import load_revision

        try:
            previous = load_revision(args.compare)
        except Exception as err:  # no git, no such revision: time this tree alone
            print(f"  (no previous revision {args.compare!r}: {type(err).__name__}; timing this tree alone)")
    w = bench_weights(args.sizes, args.full, rng, previous, args.rounds)
    f = None if args.skip_frame else bench_frame(args.frames, rng, previous, args.rounds)

    print(f"\nsummary (issue 12 targets) {machine_tag()}")
    met = lambda ok: "met" if ok else "NOT met"
    if 1000 in w:
        t = 1e6 * w[1000]["weights"]
        print(f"  N = 1000 weights {t:.1f} us (target <= {TARGET_WEIGHTS_1000_US:g} us: "
              f"{met(t <= TARGET_WEIGHTS_1000_US)}); RBFInterpolator / this = "
              f"{w[1000]['speedup_scipy']:.1f}x (target >= {TARGET_SPEEDUP_1000:g}x: "
              f"{met(w[1000]['speedup_scipy'] >= TARGET_SPEEDUP_1000)})" + _prev(w[1000]["speedup_prev"]))
    floors = ", ".join(f"N = {n} {1e6 * w[n]['floor']:.1f} us" for n in (5, 10, 1000) if n in w)
    print(f"  numpy floor on this machine (exp(K q) alone): {floors}: a target below it needs compiled code")
    small = [n for n in (5, 10) if n in w]
    for n in small:
        t = 1e6 * w[n]["weights"]
        print(f"  N = {n:<4} weights {t:.1f} us (target <= {TARGET_WEIGHTS_10_US:g} us: "
              f"{met(t <= TARGET_WEIGHTS_10_US)}); RBFInterpolator / this = {w[n]['speedup_scipy']:.1f}x "
              f"(target >= {TARGET_SPEEDUP_10:g}x at N = 10: "
              f"{met(w[n]['speedup_scipy'] >= TARGET_SPEEDUP_10)})" + _prev(w[n]["speedup_prev"]))
    for n in [n for n in (5, 10, 1000) if n in w and np.isfinite(w[n]["compiled"])]:
        t = 1e6 * w[n]["compiled"]
        target = TARGET_WEIGHTS_1000_US if n == 1000 else TARGET_WEIGHTS_10_US
        factor = TARGET_SPEEDUP_1000 if n == 1000 else TARGET_SPEEDUP_10
        print(f"  compiled: N = {n:<4} weights {t:.1f} us (target <= {target:g} us: {met(t <= target)}); "
              f"RBFInterpolator / compiled = {w[n]['speedup_scipy_compiled']:.1f}x (target >= {factor:g}x: "
              f"{met(w[n]['speedup_scipy_compiled'] >= factor)})")
    if f:
        print(f"  pillow frame (one contact) {1e3 * f['frame']:.3f} ms (target <= {TARGET_FRAME_MS:g} ms: "
              f"{met(1e3 * f['frame'] <= TARGET_FRAME_MS)})"
              + (f"; prev / this = {f['speedup']:.2f}x" if "speedup" in f else ""))
        if np.isfinite(f["compiled"]):
            print(f"  compiled: pillow frame (one contact) {1e3 * f['compiled']:.3f} ms (target <= "
                  f"{TARGET_FRAME_MS:g} ms: {met(1e3 * f['compiled'] <= TARGET_FRAME_MS)})")
    load = os.getloadavg()[0]
    print(f"  load average at the end {load:.2f} on {os.cpu_count()} cpus"
          + (" (contended: the absolute times are upper bounds; the ratios are interleaved)"
             if load > 0.8 * (os.cpu_count() or 1) else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
