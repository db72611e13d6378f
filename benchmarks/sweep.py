"""Sweep throughput: Table 2 (60 s) points per second with 1 and 2 local workers and with a
Dask LocalCluster of 2, against a shell loop of `cosim run` over the same points; the parallel
efficiency, and the per-point cost beyond the simulation itself (reset, parameters, metrics,
the row), from each point's wall time against a bare Sampler.run of the same system.

    python benchmarks/sweep.py --fmus out/fmus [--points 8]
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cosim import master, scenario, system
from cosim import studies as sw

ROOT = Path(__file__).resolve().parent.parent
JANUS = ROOT / "examples" / "janus"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fmus", required=True, help="the Janus FMUs (cosim build --robot ... --out DIR)")
    ap.add_argument("--points", type=int, default=8)
    args = ap.parse_args(argv)
    grid = [f"pid1.Kp={','.join(str(10 + 5 * k) for k in range(args.points))}"]
    system_file, table2 = JANUS / "pid.toml", JANUS / "table2.toml"
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, options in (("1 worker", dict(workers=1)), ("2 workers", dict(workers=2)),
                               ("Dask LocalCluster, 2", dict(workers=2, dask_local=True))):
            start = time.perf_counter()
            t = sw.sweep(system_file, table2, grid, fmus=args.fmus, out=Path(tmp) / label.split()[0], **options)
            wall = time.perf_counter() - start
            rows.append((label, wall, t))
        # the baseline: one `cosim run` process per point
        start = time.perf_counter()
        for k in range(args.points):
            text = system_file.read_text().replace("Kp = 30.0", f"Kp = {10 + 5 * k}.0")
            copy = Path(tmp) / f"point{k}.toml"
            copy.write_text(text.replace('fmu_dir = "../../out/fmus"', f'fmu_dir = "{Path(args.fmus).resolve()}"'))
            subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(copy), "--scenario", str(table2),
                            "--out", str(Path(tmp) / f"run{k}")], check=True, capture_output=True, cwd=tmp)
        shell = time.perf_counter() - start
    # the simulation alone: a bare Sampler.run of each point, fresh instances, in this process
    spec = system.load(system_file, args.fmus)
    sc = scenario.load(table2)
    record = list(dict.fromkeys(spec.desired + spec.measured + spec.signals))
    bare = []
    for k in range(args.points):
        spec.components["pid1"].parameters["Kp"] = 10 + 5 * k
        sampler = master.Sampler(system.instantiate(spec), spec.connections, spec.period)
        start = time.perf_counter()
        sampler.run(sc.stop_time, record, sc)
        bare.append(time.perf_counter() - start)
    bare = np.array(bare)
    one = rows[0][1]
    print(f"Table 2 (60 s), {args.points} points of pid1.Kp; a bare Sampler.run of a point takes "
          f"{np.median(bare) * 1e3:.0f} ms (median)")
    print("| backend | wall time | points/s | parallel efficiency | per point (median) | beyond the simulation |")
    print("| --- | --- | --- | --- | --- | --- |")
    for label, wall, t in rows:
        workers = 1 if label == "1 worker" else 2
        per_point = float(np.median(t["wall_s"]))
        beyond = float(np.median(t.sort_values("point")["wall_s"].values / bare - 1))
        print(f"| {label} | {wall:.2f} s | {args.points / wall:.1f} | {one / (wall * workers) * 100:.0f} % | "
              f"{per_point * 1e3:.0f} ms | {beyond * 100:+.0f} % |")
    print(f"| shell loop of `cosim run` | {shell:.2f} s | {args.points / shell:.1f} | | "
          f"{shell / args.points * 1e3:.0f} ms | {(shell / args.points / np.median(bare) - 1) * 100:+.0f} % |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
