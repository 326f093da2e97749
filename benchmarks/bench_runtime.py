"""Benchmarks of ddenrich.runtime (prints; never a timed test).

    python benchmarks/bench_runtime.py [--full] [--frames 300] [--sizes 10 100 1000 10000]

1. ``Enricher.weights`` for N = 10, 100, 1000, 10000 examples (D_rho = 40, D_u = 36) against
   ``scipy.interpolate.RBFInterpolator`` (Gaussian kernel, the same width, smoothing = lambda,
   no polynomial) and scikit-learn's ``KernelRidge`` (rbf kernel, alpha = lambda) predicting
   the same blend. The comparison data set has one deformation for every example (d_u = 0),
   where the kernel is exactly a Gaussian RBF of the site vectors, so all three predict the
   same stamp: the largest difference is printed. Each figure is printed with its ratio.
   scipy/scikit-learn at N = 10000 need an N x N dense solve (minutes, ~3 GB); they run with
   ``--full`` only.
2. A whole ``BoundEnricher.enrich`` frame on the default scene's pillow (configs/pillow.toml:
   gmsh coarse mesh when available, else a box of the pillow's size at the coarse size),
   28 synthetic examples, the scene's window h, stamp radius and resolution; also the
   ``fast=False`` path (the batch descriptor functions every frame). ``--compare REV`` times
   git revision REV's runtime in the same run, interleaved (benchmarks/_revision.py).

Timings are the median of repeated single calls on one BLAS thread (threadpoolctl), the
paper's "single 3 GHz core" setting. The BLAS library, its kernel (architecture) and the
OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE variables are printed first; the machine's load average
is printed before and after, since a shared machine inflates every figure.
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
TARGET_WEIGHTS_US = 20.0  # N = 1000 (paper: 200 us on a 3 GHz core)
TARGET_SPEEDUP = 20.0  # against RBFInterpolator
TARGET_FRAME_MS = 1.5  # a whole pillow frame (paper: 14 ms)


def _median_time(fn, *, min_time=0.3, max_calls=20000) -> float:
    """Median wall time of single calls (seconds), after a warm-up."""
    for _ in range(3):
        fn()
    t0 = time.perf_counter()
    fn()
    one = max(time.perf_counter() - t0, 1e-7)
    calls = int(min(max_calls, max(15, min_time / one)))
    samples = np.empty(calls)
    for i in range(calls):
        t = time.perf_counter()
        fn()
        samples[i] = time.perf_counter() - t
    return float(np.median(samples))


def _environment() -> None:
    import threadpoolctl

    print("environment")
    print(f"  python {platform.python_version()}, numpy {np.__version__}, machine {platform.machine()}, "
          f"{os.cpu_count()} cpus; load average {os.getloadavg()[0]:.2f}")
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    print(f"  cpu {cpu or 'unknown'}")
    for var in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
        print(f"  {var}={os.environ.get(var, '(unset)')}")
    for lib in threadpoolctl.threadpool_info():
        print(f"  BLAS {lib.get('internal_api')} {lib.get('version')} kernel={lib.get('architecture')} "
              f"threads={lib.get('num_threads')} ({Path(lib.get('filepath', '')).name})")


# -- 1. weights ----------------------------------------------------------------------------


def bench_weights(sizes, full: bool, rng) -> dict:
    from scipy.interpolate import RBFInterpolator
    from sklearn.kernel_ridge import KernelRidge
    from threadpoolctl import threadpool_limits

    from ddenrich.runtime import BlendModel, Enricher, ExampleSet
    from ddenrich.runtime._kernel import ExampleKeys

    G, sigma_rho, sigma_u, lam, k = 16, 0.6, 0.4, 1e-8, 8
    P = 3 * G * G
    print(f"\n1. weights: D_rho = 40, D_u = 36, blend payload {G}x{G}x3 = {P} values, sigma_rho = {sigma_rho}, "
          f"lambda = {lam:g}, top_k = {k}; one BLAS thread; median of single calls")
    header = (f"  {'N':>6} | {'weights':>10} {'+top-k':>10} {'+all N':>10} | {'RBFInterp':>10} {'ratio':>7} "
              f"{'ratio all':>9} | {'KernelRidge':>11} {'ratio':>7} | {'max diff':>8}")
    print(header)
    print("  " + "-" * (len(header) - 2))
    results = {}
    for N in sizes:
        site = rng.normal(size=(N, 40)) * 0.3
        de_real = rng.normal(size=(N, 36))
        de_same = np.tile(rng.normal(size=36), (N, 1))  # d_u = 0: eq. 15 is a Gaussian RBF of the site
        stamps = rng.normal(size=(N, G, G, 3))
        q_site = rng.normal(size=40) * 0.3
        q_def = rng.normal(size=36)
        compare = full or N <= 2000
        ref = kr = None
        if compare:
            ref = RBFInterpolator(site, stamps.reshape(N, -1), kernel="gaussian", epsilon=1 / (np.sqrt(2) * sigma_rho),
                                  smoothing=lam, degree=-1)
            kr = KernelRidge(alpha=lam, kernel="rbf", gamma=1 / (2 * sigma_rho**2)).fit(site, stamps.reshape(N, -1))
        if N <= 2000:
            model = BlendModel.fit(ExampleSet.from_arrays(site, de_same, stamps), sigma_rho, sigma_u,
                                   regularization=lam, top_k=k)
        else:  # folding 10^4 examples is an offline O(N^3) eigendecomposition; reuse scipy's coefficients
            coeff = ref._coeffs.reshape(N, G, G, 3) if ref is not None else rng.normal(size=(N, G, G, 3))
            model = BlendModel(ExampleKeys.build(site, de_same, "ncc"), np.ascontiguousarray(coeff),
                               np.ones((N, G, G), bool), 1.0, sigma_rho, sigma_u, "rbf", lam, k,
                               tuple(f"ex{i}" for i in range(N)), None, 3, 2)
        full_model = BlendModel(model.keys, model.coefficients, model.masks, 1.0, sigma_rho, sigma_u, "rbf", lam,
                                None, model.example_keys, None, 3, 2)
        en = Enricher(model)
        # the realistic keys (random deformations) cost the same; time those for "weights"
        en_real = Enricher(BlendModel(ExampleKeys.build(site, de_real, "ncc"), model.coefficients, model.masks, 1.0,
                                      sigma_rho, sigma_u, "rbf", lam, k, model.example_keys, None, 3, 2))
        diff = float("nan")
        with threadpool_limits(1):
            t_w = _median_time(lambda: en_real.weights(q_site, q_def))
            t_k = _median_time(lambda: model.blend_stamp(en.weights(q_site, de_same[0])))
            t_all = _median_time(lambda: full_model.blend_stamp(en.weights(q_site, de_same[0])))
            t_rbf = t_kr = float("nan")
            if compare:
                qq = q_site[None, :]
                t_rbf = _median_time(lambda: ref(qq), min_time=0.5)
                t_kr = _median_time(lambda: kr.predict(qq), min_time=0.5)
                ours = full_model.blend_stamp(en.weights(q_site, de_same[0]))[0].ravel()
                diff = max(float(np.abs(ours - ref(qq)[0]).max()), float(np.abs(ours - kr.predict(qq)[0]).max()))
        results[N] = {"weights": t_w, "topk": t_k, "all": t_all, "rbf": t_rbf, "kr": t_kr, "diff": diff}
        us = lambda t: f"{1e6 * t:8.1f}us" if np.isfinite(t) else f"{'(--full)':>10}"
        rat = lambda a, b: f"{a / b:6.0f}x" if np.isfinite(a) else f"{'-':>7}"
        print(f"  {N:>6} | {us(t_w)} {us(t_k)} {us(t_all)} | {us(t_rbf)} {rat(t_rbf, t_w)} {rat(t_rbf, t_all):>9} | "
              f"{us(t_kr):>11} {rat(t_kr, t_w)} | {diff:8.1e}")
    print("  weights = Enricher.weights (the O(N D) kernel weights); +top-k = weights and the run-time blend of")
    print(f"  the {k} largest; +all N = the blend over every example (what RBFInterpolator/KernelRidge compute).")
    print("  ratio = their single-query prediction time / our weights time; ratio all = / our +all N time.")
    return results


# -- 2. a whole pillow frame ---------------------------------------------------------------


def _pillow_object():
    """Coarse pillow: gmsh mesh of configs/pillow.toml, else a box of its size at its coarse size."""
    from ddenrich.descriptors import boundary_surface, mesh_quadrature
    from ddenrich.descriptors.synthetic import box_tet_mesh

    sys.path.insert(0, str(ROOT))
    from ddenrich.acquisition.config import load_scene

    cfg = load_scene(ROOT / "configs" / "pillow.toml")
    source = "gmsh coarse mesh of configs/pillow.toml"
    try:
        from ddenrich.acquisition import meshing

        with tempfile.TemporaryDirectory() as d:
            m = meshing.build_coarse_mesh(cfg, out_dir=d)
            nodes, tets = meshing.mesh_arrays(m.data.mesh)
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
        for depth, drag in ((0.01, (0, 0)), (0.02, (0, 0)), (0.03, (0, 0)), (0.015, (0.01, 0)), (0.015, (0.02, 0)),
                            (0.015, (0, 0.01)), (0.015, (0, 0.02))):
            m = descriptors.deformation_descriptor(X, V, dent(p, depth, h, drag), p, h)
            B = descriptors.stamping_frame(n, s, m)
            sites.append(s.in_frame(B).vector)
            defs.append(m.in_frame(B).vector)
            rr = np.sqrt(PX**2 + PY**2) / R
            st = np.zeros((G, G, 3))
            st[..., 2] = depth * 0.2 * np.cos(8 * rr) * np.clip(1 - rr, 0, None) ** 2
            stamps.append(st)
    ex = runtime.ExampleSet.from_arrays(np.array(sites), np.array(defs), np.array(stamps), stamp_radius=R, h=h)
    return ex, runtime.BlendModel.fit(ex, 0.05, 0.3, metric="ncc+magnitude", regularization=1e-8, top_k=top_k)


def bench_frame(frames: int, rng, compare: str | None = None, reps: int = 5) -> dict:
    """A whole enrich frame on the pillow; with ``compare`` (a git revision) that revision's
    runtime is timed in the same run, interleaved (benchmarks/_revision.py)."""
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
    versions = [("this tree", runtime, descriptors)]
    if compare:
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from _revision import load_revision

        other = load_revision(compare)
        versions.append((f"revision {other.rev}", other.runtime, other.descriptors))
    bound = {}
    for label, rt, d in versions:
        ex, model = _frame_model(rt, d, X, V, surf, h, R, G, cfg.fit.top_k, dent, acq)
        en = rt.Enricher(model)
        t0 = time.perf_counter()
        bound[label] = (en.bind(X, V, surf.points, surf.normals, surf.triangles, density=density),
                        en.bind(X, V, surf.points, surf.normals, surf.triangles, density=density, fast=False),
                        time.perf_counter() - t0)

    t = np.linspace(0, 2 * np.pi, frames, endpoint=False)
    path = np.column_stack([centre[0] + 0.3 * span[0] * np.cos(t), centre[1] + 0.3 * span[1] * np.sin(t),
                            np.full(frames, centre[2])])
    states = [(p, dent(p, 0.015, h, (0.005 * np.cos(a), 0.005 * np.sin(a)))) for p, a in zip(path, t)]
    fast0 = bound["this tree"][0]
    windows, touched = [], []
    for p, u in states[: min(50, frames)]:
        r = fast0.enrich(p, u)
        win = fast0.window.row(r.contact_vertex)
        windows.append(int((((X[win] - r.contact_point) ** 2).sum(1) <= (fast0.cutoff * h) ** 2).sum()))
        touched.append(r.vertices.size)
    timings = {label: {"frame": [], "two": [], "reference": []} for label in bound}
    with threadpool_limits(1):
        for p, u in states:  # warm
            for fast, _, _ in bound.values():
                fast.enrich(p, u)
        for _ in range(reps):  # interleaved, so that both versions see the same machine load
            for label, (fast, ref, _) in bound.items():
                samples = np.empty(frames)
                for i, (p, u) in enumerate(states):
                    s0 = time.perf_counter()
                    fast.enrich(p, u)
                    samples[i] = time.perf_counter() - s0
                timings[label]["frame"].append(float(np.median(samples)))
                timings[label]["reference"].append(float(np.median([_one(ref, p, u) for p, u in states[: min(60, frames)]])))
                timings[label]["two"].append(float(np.median([
                    _one(fast, np.stack([p, states[(i + frames // 2) % frames][0]]), u + states[(i + frames // 2) % frames][1])
                    for i, (p, u) in enumerate(states[:60])])))
    print(f"\n2. a whole enrich frame on the pillow ({source})")
    print(f"  material points M = {X.shape[0]}, surface vertices S = {surf.points.shape[0]}, triangles {surf.triangles.shape[0]}")
    print(f"  window h = {h}, cutoff 5h: {np.median(windows):.0f} window points per frame (median; precomputed "
          f"candidates ~{np.mean(fast0.window.sizes):.0f} per cell)")
    print(f"  stamp {G}x{G}, R = {R}: {np.median(touched):.0f} surface vertices get offsets per frame")
    print(f"  examples N = 28, blend rbf over top_k = {cfg.fit.top_k}; bind {1e3 * bound['this tree'][2] / 2:.0f} ms (once)")
    print(f"  median frame time over {frames} frames; the smallest of {reps} interleaved repetitions")
    out = {}
    for label, tm in timings.items():
        best = {k: min(v) for k, v in tm.items()}
        print(f"  {label:22s} one contact {1e3 * best['frame']:7.3f} ms, two contacts {1e3 * best['two']:7.3f} ms, "
              f"batch-API path (fast=False) {1e3 * best['reference']:7.3f} ms")
        out[label] = best
    now = out["this tree"]
    print(f"  one contact: target {TARGET_FRAME_MS} ms -> {TARGET_FRAME_MS / now['frame'] / 1e3:.1f}x under; paper 14 ms -> "
          f"{14e-3 / now['frame']:.0f}x faster; the batch-API path is {now['reference'] / now['frame']:.1f}x the "
          f"prepared path")
    if compare:
        prev = out[versions[1][0]]
        print(f"  this tree / {versions[1][0]}: one contact {now['frame'] / prev['frame']:.2f}, two contacts "
              f"{now['two'] / prev['two']:.2f}, fast=False {now['reference'] / prev['reference']:.2f}")
    return {**now, **({"previous": out[versions[1][0]]} if compare else {})}


def _one(bound, p, u) -> float:
    s = time.perf_counter()
    bound.enrich(p, u)
    return time.perf_counter() - s


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--full", action="store_true", help="also run scipy/scikit-learn at N = 10000 (minutes, ~3 GB)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000, 10000])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--skip-frame", action="store_true")
    parser.add_argument("--compare", metavar="REV", help="also time the frame of git revision REV in the same run "
                        "(interleaved; e.g. HEAD~1)")
    parser.add_argument("--reps", type=int, default=5, help="interleaved repetitions of the frame timing")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(20261214)
    _environment()
    w = bench_weights(args.sizes, args.full, rng)
    f = None if args.skip_frame else bench_frame(args.frames, rng, compare=args.compare, reps=args.reps)
    print("\nsummary (targets)")
    if 1000 in w:
        r = w[1000]
        print(f"  N = 1000 weights {1e6 * r['weights']:.1f} us (target <= {TARGET_WEIGHTS_US} us: "
              f"{'met' if 1e6 * r['weights'] <= TARGET_WEIGHTS_US else 'NOT met'}); paper 200 us -> "
              f"{200e-6 / r['weights']:.0f}x faster")
        if np.isfinite(r["rbf"]):
            print(f"  N = 1000 vs RBFInterpolator: {r['rbf'] / r['weights']:.0f}x (weights), {r['rbf'] / r['all']:.0f}x "
                  f"(whole blend over all N) (target >= {TARGET_SPEEDUP:.0f}x: "
                  f"{'met' if r['rbf'] / r['weights'] >= TARGET_SPEEDUP else 'NOT met'})")
    if f:
        print(f"  pillow frame {1e3 * f['frame']:.3f} ms (target <= {TARGET_FRAME_MS} ms: "
              f"{'met' if 1e3 * f['frame'] <= TARGET_FRAME_MS else 'NOT met'})")
    print(f"  load average at the end {os.getloadavg()[0]:.2f} on {os.cpu_count()} cpus"
          + (" (contended: rerun when the machine is idle)" if os.getloadavg()[0] > 0.8 * (os.cpu_count() or 1) else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
