"""The Plant's cost against the robot's size.

One URDF's Plant FMU stepped alone (generic drives, the default start pose, no input), for an
instruction counter: the Plant's cost without the rest of the loop, on a machine where
wall-clock times mean little:

    python benchmarks/plant.py ROBOT.urdf OUT [SECONDS]       # builds OUT/Plant_fmi2.fmu once
    valgrind --tool=callgrind --collect-atstart=no --toggle-collect=fmi2DoStep \\
        python benchmarks/plant.py ROBOT.urdf OUT 0.3          # instructions of 31 steps

The scaling table (issue 22): generated planar chains of N links (N = 2 .. 64 by default),
each the PID system `cosim system` writes for it, started 0.1 rad off the hanging pose;
microseconds per sample of the compiled cycle and of the monolithic C loop
(benchmarks/monolithic.py), each timed within one run of its own over the same samples
n .. 2n - 1 (n = --samples for every row: the work per sample varies over a run, the robot
settling, so rows timed over different stretches would not compare) on the same clock, medians
over the repeats with their range, the host's CPU steal beside each row, and the solver's work
per sample over those samples (forward-dynamics calls, LU factorizations, Newton iterations,
the Newton system's order) from the Plant's counters:

    python benchmarks/plant.py --scaling [--joints 2 4 8 16 24 32 48 64] [--samples 1000] [--repeats 5]
        [--robots janus talos_full_v2 ...]   # rows for robots too (example-robot-data's: generic drives, base welded)

Run it on an otherwise idle machine; the growth t(64) / t(8) is printed (linear: 8).

One row's PID system alone (a chain of N links as cN, or a robot as for --robots), for an
instruction counter: built into OUT once, then SAMPLES samples of the compiled cycle and the
Plant's work per sample; the instructions of a sample are the difference of two runs' over
their difference in samples (the start and the build left out):

    python benchmarks/plant.py --cycle c64 OUT        # builds once
    valgrind --tool=callgrind --collect-atstart=no --toggle-collect=fmi2DoStep \\
        python benchmarks/plant.py --cycle c64 OUT 300     # and again with 100
"""
from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from cosim.cli.common import Parser, positive_whole  # noqa: E402
from cosim.fmi import build  # noqa: E402
from cosim.robot import generate, urdf as robot
from cosim.core import master
from cosim.files import system
from cosim.core.fmu import FMU  # noqa: E402
from cosim.core.measures import cpu_times, steal_fraction  # noqa: E402
import monolithic  # noqa: E402

WORK = ("solver_accelerations", "solver_factorizations", "solver_iterations", "solver_newton_size")


def chain_urdf(path: Path, n: int) -> Path:
    """A chain of n links hanging 0.1 m apart on joints about y, inside stops at +-1.5 rad, with no
    effort limit (0): its generic drives are sized from the gravity over its range, as `cosim system`
    sizes any such robot's (a fixed limit would leave a long chain unable to hold itself)."""
    inertial = ('<inertial><origin xyz="0.01 0.005 -0.05"/><mass value="1"/><inertia ixx="0.004" ixy="0.0002" '
                'ixz="0" iyy="0.005" iyz="0.0001" izz="0.003"/></inertial>')
    links = "".join(f'<link name="l{k}">{inertial}</link>' for k in range(n))
    joints = "".join(f'<joint name="j{k}" type="revolute"><parent link="{"world" if k == 0 else f"l{k - 1}"}"/>'
                     f'<child link="l{k}"/><origin xyz="0 0 {-0.1 if k else 0}"/><axis xyz="0 1 0"/>'
                     '<limit lower="-1.5" upper="1.5" effort="0" velocity="3"/></joint>' for k in range(n))
    path.write_text(f'<?xml version="1.0"?><robot name="chain{n}"><link name="world"/>{links}{joints}</robot>')
    return path


def chain_system(n: int, folder: Path):
    """The PID system of an n-link chain, its FMUs built into folder, every joint 0.1 rad off
    the hanging pose (the loop holds the chain there against gravity)."""
    return robot_system(robot.load(chain_urdf(folder / f"chain{n}.urdf", n), generic=True), folder, [0.1] * n)


def robot_system(r, folder: Path, start=None):
    """The PID system of a loaded robot, its FMUs built into folder, at start (default: the
    default start pose, inside the limits)."""
    reqs = [build.Request(b, r.n) for b in build.CONTROL_BLOCKS]
    reqs += [build.Request(b, r.n, r.starts(b)) for b in build.ROBOT_BLOCKS]
    build.build(reqs, folder / "fmus", (2,))
    path = folder / "pid.toml"
    start = start if start is not None else robot.start_pose(r)
    path.write_text(generate.system_toml(r, "pid", fmu_dir=str(folder / "fmus"), start=start))
    return system.load(path)


#: how a run is timed: this thread's CPU time (what the host gave to others left out: on a shared
#: virtual machine the wall clock's share of it swamps the differences measured), or the wall clock
CLOCKS = {"cpu": time.thread_time, "wall": time.perf_counter}


def _run(spec, samples: int, clock: str):
    """(seconds, the Plant's work counters at the end) of one compiled-cycle run."""
    sampler = master.Sampler(system.instantiate(spec), spec.connections, spec.period, native=True)
    t = CLOCKS[clock]()
    res = sampler.run(samples * spec.period, [("plant", k) for k in WORK])
    return CLOCKS[clock]() - t, {k: float(res[f"plant.{k}"][-1]) for k in WORK}


def stretch(sampler, n: int, clock, record):
    """(clock's difference over samples n .. 2n - 1, the recorded columns of samples 0 .. 2n) of
    one run of the compiled cycle.

    Why this way: the cycle is driven as Sampler.run drives it (the components initialized,
    then rc_run for runs of samples, no wall-time limit) in three calls: samples 0 .. n - 1,
    then n .. 2n - 1 between two reads of clock (this thread's CPU time, as the monolithic
    loop's), then the row of sample 2n. Inside the difference besides those samples: one
    call from Python, some us over the whole stretch. (The cycle runs a scenario's commands
    itself, so a command no longer hands it back to Python at a sample.)"""
    cycle, h = sampler.native_cycle(record), sampler.period  # built once a run, outside the clock
    if cycle is None:
        sys.exit("plant.py: no compiled cycle here (schedule.c did not build): nothing to time")
    rows = np.zeros((2 * n + 1, len(record) + 1))
    for comp in sampler.components.values():
        comp.initialize(0.0, h)
    try:
        _samples(cycle, rows, 0, n, h)
        before = clock()
        _samples(cycle, rows, n, n, h)
        elapsed = clock() - before
        _samples(cycle, rows, 2 * n, 1, h, step=False)
    finally:
        for comp in sampler.components.values():
            comp.terminate()
    return elapsed, {f"{c}.{p}": rows[:, 1 + k] for k, (c, p) in enumerate(record)}


def _samples(cycle, rows, k0: int, n: int, h: float, step: bool = True) -> None:
    """Samples k0 .. k0 + n - 1 of the compiled cycle into rows[k0:], each stepped (the last
    one only if step); a failed call raises."""
    written, failure = cycle.run(rows[k0:], k0, n, 0.0, h, step, seconds=None)
    if failure is not None:
        raise failure.error()
    if written != n:
        raise RuntimeError(f"plant.py: the compiled cycle stopped at sample {k0 + written} (a signal?)")


def compiled_cycle(spec, n: int, clock: str = "cpu") -> tuple[float, dict]:
    """Microseconds per sample of the compiled cycle over samples n .. 2n - 1 of one run
    (stretch), and the Plant's work per sample over the same samples."""
    sampler = master.Sampler(system.instantiate(spec), spec.connections, spec.period, native=True)
    seconds, res = stretch(sampler, n, CLOCKS[clock], [("plant", k) for k in WORK])
    counters = {k: res[f"plant.{k}"] for k in WORK}
    work = {k: float(counters[k][2 * n] - counters[k][n]) / n for k in WORK[:3]}
    work[WORK[3]] = float(counters[WORK[3]][2 * n])
    return seconds / n * 1e6, work



def robots_by_name(names) -> list:
    """(label, loaded robot) of each name: Janus (its own drives), or an example-robot-data URDF
    of that name (generic drives, its base welded), or a URDF file."""
    import robots as erd  # benchmarks/robots.py: example-robot-data's URDFs
    found = []
    for name in names:
        if name == "janus":
            found.append(("Janus", robot.load(ROOT / "examples" / "janus" / "janus.urdf")))
            continue
        path = Path(name) if name.endswith(".urdf") else next((u for u in erd.urdfs() if u.stem == name), None)
        if path is None:
            sys.exit(f"plant.py: no URDF named {name}")
        found.append((path.stem, robot.load(path, generic=True, fixed_base=True)))
    return found


def scaling(joints, samples: int, repeats: int, robots_named=(), clock: str = "cpu") -> None:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cases = [(f"{n}", n, None) for n in joints] + [(label, r.n, r) for label, r in robots_by_name(robots_named)]
        for label, n, r in cases:
            folder = Path(tmp) / f"case-{label}"
            folder.mkdir()
            spec = chain_system(n, folder) if r is None else robot_system(r, folder)
            program = monolithic.compile_program(spec, folder / "monolithic")
            cycle, mono, steal = [], [], []
            n_run = samples  # every row over the same samples: the work per sample varies over a run
            for _ in range(repeats):
                cpu = cpu_times()
                us, work = compiled_cycle(spec, n_run, clock)
                cycle.append(us)  # and the monolithic loop over the same samples n .. 2n - 1
                mono.append(monolithic.time_per_sample(program, n_run, clock, skip=n_run))
                steal.append(100 * (steal_fraction(cpu, cpu_times()) or 0.0))
            rows.append((label, cycle, mono, max(steal), work))
            print(f"{label}: {statistics.median(cycle):.1f} us per sample over samples {n_run} .. {2 * n_run - 1}",
                  file=sys.stderr)
    print(f"Generated chains of N links (and robots by name), PID system, samples n .. 2n - 1 of 10 ms "
          f"(n = {samples} for every row, both loops timed within a run over the same samples), {repeats} repeats "
          f"(medians, microseconds per sample of {('CPU', 'wall')[clock == 'wall']} time, range in parentheses)")
    print("| joints N (robot) | compiled cycle | monolithic C loop | ratio | ABA calls / sample | LU / sample "
          "| Newton its / sample | Newton order | host steal |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n, cycle, mono, steal, w in rows:
        c, m = statistics.median(cycle), statistics.median(mono)
        print(f"| {n} | {c:.1f} ({min(cycle):.1f}..{max(cycle):.1f}) | {m:.1f} ({min(mono):.1f}..{max(mono):.1f}) "
              f"| {c / m:.2f} | {w['solver_accelerations']:.1f} | {w['solver_factorizations']:.2f} "
              f"| {w['solver_iterations']:.1f} | {w['solver_newton_size']:.0f} | {steal:.1f} % |")
    med = {n: statistics.median(cycle) for n, cycle, *_ in rows}
    its = {n: w["solver_iterations"] for n, _, _, _, w in rows}
    if "8" in med and "64" in med:  # the work a sample follows the motion, which differs by chain
        print(f"t(64) / t(8) = {med['64'] / med['8']:.1f} (linear: 8, the target: at most 12); per Newton "
              f"iteration {med['64'] / its['64'] / (med['8'] / its['8']):.1f} ({its['64']:.1f} and {its['8']:.1f} "
              "a sample)")


def cycle(case: str, out: Path, samples: int) -> int:
    """The PID system of case (cN: a chain of N links; else a robot's name) built into out
    once; samples samples of its compiled cycle, the Plant's work per sample printed."""
    if not (out / "pid.toml").exists():
        out.mkdir(parents=True, exist_ok=True)
        if case[:1] == "c" and case[1:].isdigit():
            chain_system(int(case[1:]), out)
        else:
            robot_system(robots_by_name([case])[0][1], out)
    if samples > 0:
        spec = system.load(out / "pid.toml")
        _, work = _run(spec, samples, "cpu")
        print({k: round(v / samples, 3) for k, v in work.items() if k != WORK[3]})
    return 0


def single(argv) -> int:
    r = robot.load(argv[0], generic=True)
    out = Path(argv[1])
    if not (out / "Plant_fmi2.fmu").exists():
        build.build([build.Request("Plant", r.n, r.starts("Plant"))], out, (2,))
    if len(argv) == 3:
        start = {f"InitialPos[{i}]": q for i, q in enumerate(robot.start_pose(r), start=1)}
        plant = FMU(out / "Plant_fmi2.fmu").instantiate("plant", start)
        master.Sampler({"plant": plant}, [], 0.01).run(float(argv[2]), [("plant", "q[1]")])
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--scaling"]:
        p = Parser(description="the Plant's scaling table")
        p.add_argument("--scaling", action="store_true")
        p.add_argument("--joints", type=lambda t: positive_whole(t, "must be a positive whole number of links"),
                       nargs="+", default=[2, 4, 8, 16, 24, 32, 48, 64])
        p.add_argument("--samples", type=int, default=1000,
                       help="n: every row times samples n .. 2n - 1 (the same stretch of each run)")
        p.add_argument("--repeats", type=int, default=5)
        p.add_argument("--clock", choices=CLOCKS, default="cpu",
                       help="time the runs by this thread's CPU time (default) or the wall clock")
        p.add_argument("--robots", nargs="*", default=[], metavar="NAME",
                       help="rows for robots too: janus, an example-robot-data URDF's name (talos_full_v2), a .urdf")
        args = p.parse_args(argv)
        scaling(args.joints, args.samples, args.repeats, args.robots, args.clock)
        return 0
    if argv[:1] == ["--cycle"]:
        if len(argv) not in (3, 4) or (len(argv) == 4 and not argv[3].isdigit()):
            print("plant.py: --cycle takes a case (c64, talos_full_v2), a folder and optionally a number of samples",
                  file=sys.stderr)
            return 2
        return cycle(argv[1], Path(argv[2]), int(argv[3]) if len(argv) == 4 else 0)
    if argv[:1] in (["-h"], ["--help"]):
        print(__doc__)
        return 0
    if len(argv) not in (2, 3) or argv[0].startswith("-"):
        print("plant.py: takes ROBOT.urdf OUT [SECONDS], --scaling [options] or --cycle CASE OUT [SAMPLES]"
              " (see plant.py --help)", file=sys.stderr)
        return 2
    return single(argv)


if __name__ == "__main__":
    sys.exit(main())
