"""Acquisition throughput: examples per minute on 1 rank and on 2 MPI ranks, same scene.

    .venv/bin/python benchmarks/bench_acquire.py [--scene configs/cube.toml] [--points 4]

Runs `ddenrich acquire` three times on copies of the scene (fresh output folders, the
meshes generated once beforehand so that only the solves are timed): serially, under
`mpiexec -n 2` with two groups of one rank (two examples solved at once), and with one
group of two ranks (each example solved on 2 ranks). Prints the wall time and examples per
minute of each and the ratios to the serial run. A script that prints, not a test.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def scene_copy(src: Path, folder: Path, points: int) -> Path:
    """The scene with its output in ``folder`` and ``points`` explicit acquisition points."""
    text = src.read_text()
    data = tomllib.loads(text)
    out = folder / "out"
    text = re.sub(r'(?m)^output\s*=.*$', f'output = "{out}"', text, count=1)
    if points:
        # points spread over the top face (objects are centred in x, y and stand on z = 0);
        # they are snapped to the nearest surface vertex
        obj = data["object"]
        sx, sy, sz = (float(v) for v in obj.get("size", [obj.get("edge", 2.0)] * 3))
        grid = [(-0.2, -0.2), (0.2, -0.2), (-0.2, 0.2), (0.2, 0.2), (0.0, 0.0), (0.0, 0.25)]
        pts = [(sx * f, sy * g, sz) for f, g in grid[:points]]
        block = "points = [" + ", ".join(f"[{x:.6g}, {y:.6g}, {z:.6g}]" for x, y, z in pts) + "]"
        if "[sites]" in text:
            text = text.replace("[sites]", "[sites]\n" + block, 1)
        else:
            text += f"\n[sites]\n{block}\n"
    path = folder / src.name
    path.write_text(text)
    return path


def run(cmd: list[str], env=None) -> tuple[float, str]:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return dt, p.stdout


def examples_done(stdout: str) -> int:
    m = re.search(r"(\d+) examples ok", stdout)
    return int(m.group(1)) if m else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", type=Path, default=ROOT / "configs" / "cube.toml")
    ap.add_argument("--points", type=int, default=4, help="acquisition points (explicit, on the top)")
    args = ap.parse_args(argv)
    ddenrich, mpiexec = str(BIN / "ddenrich"), str(BIN / "mpiexec")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    print(f"scene {args.scene}, {args.points} acquisition points; {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        base.mkdir()
        scene = scene_copy(args.scene, base, args.points)
        # mesh once (coarse, segmentation, fine meshes): not part of the timing
        run([ddenrich, "segment", str(scene)], env)
        run([ddenrich, "mesh", str(scene)], env)
        rows = []
        for label, prefix in (("1 rank", []),
                              ("2 ranks, 2 groups of 1", [mpiexec, "-n", "2"]),
                              ("2 ranks, 1 group of 2", [mpiexec, "-n", "2"])):
            folder = Path(tmp) / label.replace(" ", "_").replace(",", "")
            shutil.copytree(base, folder)
            s = scene_copy(args.scene, folder, args.points)
            extra = ["--ranks-per-example", "2"] if "group of 2" in label else []
            dt, out = run(prefix + [ddenrich, "acquire", str(s), "--no-progress", *extra], env)
            n = examples_done(out)
            rows.append((label, dt, n))
    t1 = rows[0][1] / max(rows[0][2], 1)
    print(f"{'run':28s} {'wall s':>8s} {'examples':>9s} {'per min':>8s} {'speed-up':>9s}")
    for label, dt, n in rows:
        rate = 60.0 * n / dt if dt > 0 else float("nan")
        print(f"{label:28s} {dt:8.1f} {n:9d} {rate:8.1f} {t1 / (dt / max(n, 1)):9.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
