"""Time per sample of the Janus PID system (paper 4.1) under three masters, side by side:

- robocosim's Sampler (port order; the compiled cycle, and the Python loop for reference),
- FMPy's SSP master, fmpy.ssp.simulate_ssp, on the same system exported with `cosim export-ssp`,
- a monolithic C loop calling the same component code directly (benchmarks/monolithic.py).

Same FMUs, same step, same number of samples. Each master's fixed costs (loading, unpacking,
instantiation) are removed by timing N and 2N samples and taking the difference. Repeated,
alternating; the medians and their ratios are printed.

    python benchmarks/speed.py [--fmus DIR] [--samples N] [--repeats R]
"""
from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from cosim.fmi import build  # noqa: E402
from cosim.core import master
from cosim.robot import urdf as robot
from cosim.files import ssp, system
from cosim.cli.common import Parser
import monolithic  # noqa: E402


def janus_system(fmus: Path):
    spec = system.load(ROOT / "examples" / "janus" / "pid.toml", fmu_dir=fmus)
    # a step of the reference, so that the arm moves (FMPy's SSP master takes no commands)
    spec.components["generator"].parameters.update({"InitialPos[1]": 0.5, "InitialPos[2]": -0.3})
    return spec


def ours(spec, n, native):
    sampler = master.Sampler(system.instantiate(spec), spec.connections, spec.period, native=native)
    t = time.perf_counter()
    sampler.run(n * spec.period, spec.desired + spec.measured)
    return time.perf_counter() - t


def fmpy_ssp(path, spec, n):
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssv
    t = time.perf_counter()
    simulate_ssp(str(path), stop_time=n * spec.period - spec.period / 2, step_size=spec.period,
                 parameter_set=read_ssv(str(path), "resources/parameters.ssv"))
    return time.perf_counter() - t


def per_sample(f, n):
    """Microseconds per sample without the fixed costs: (t(2n) - t(n)) / n."""
    return (f(2 * n) - f(n)) / n * 1e6


def main():
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("--fmus", help="Janus FMUs (default: built into a temporary folder)")
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        fmus = Path(args.fmus) if args.fmus else tmp / "fmus"
        if not args.fmus:
            r = robot.load(ROOT / "examples" / "janus" / "janus.urdf")
            reqs = [build.Request(b, r.n) for b in build.CONTROL_BLOCKS]
            reqs += [build.Request(b, r.n, r.starts(b)) for b in build.ROBOT_BLOCKS]
            build.build(reqs, fmus, (2,))
        spec = janus_system(fmus)
        package = ssp.export(spec, tmp / "janus.ssp")
        program = monolithic.compile_program(spec, tmp / "monolithic")
        n = args.samples
        runs = {"robocosim (compiled cycle)": lambda k: ours(spec, k, True),
                "robocosim (Python loop)": lambda k: ours(spec, k, False),
                "fmpy.ssp.simulate_ssp": lambda k: fmpy_ssp(package, spec, k),
                "monolithic C loop": None}
        times = {name: [] for name in runs}
        for _ in range(args.repeats):
            for name, f in runs.items():
                if f is None:
                    times[name].append(monolithic.time_per_sample(program, 2 * n))
                else:
                    times[name].append(per_sample(f, n))
    med = {name: statistics.median(v) for name, v in times.items()}
    base = med["robocosim (compiled cycle)"]
    print(f"Janus PID, {n} and {2 * n} samples of {spec.period * 1e3:g} ms, {args.repeats} repeats "
          "(medians, microseconds per sample)")
    for name, m in med.items():
        spread = f"{min(times[name]):.1f}..{max(times[name]):.1f}"
        print(f"  {name:<28}{m:9.1f} us   ({spread})   {m / base:6.2f} x robocosim")
    print(f"FMPy's SSP master / robocosim: {med['fmpy.ssp.simulate_ssp'] / base:.1f}x; "
          f"robocosim / monolithic C loop: {base / med['monolithic C loop']:.2f}x")


if __name__ == "__main__":
    main()
