"""Real-time pacing of the Janus PID system at its 10 ms period and at 1 ms: wall time,
overruns and period jitter (`cosim run --realtime`), run side by side.

    python benchmarks/realtime.py [--fmus DIR] [--seconds S]
"""
from __future__ import annotations

import argparse
from pathlib import Path

from cosim.core import master
from cosim.files import scenario, system

ROOT = Path(__file__).resolve().parent.parent


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--fmus", default=str(ROOT / "out" / "fmus"))
    p.add_argument("--seconds", type=float, default=10.0)
    args = p.parse_args()
    for period in (0.01, 0.001):
        spec = system.load(ROOT / "examples" / "janus" / "pid.toml", fmu_dir=args.fmus)
        spec.components["sensor"].parameters["SamplePeriod"] = period
        for pid in ("pid1", "pid2"):  # eq. (6)'s gains are per sample: keep the continuous ones
            params = spec.components[pid].parameters
            params["Ki"] = params["Ki"] * period / spec.period
        sampler = master.Sampler(system.instantiate(spec), spec.connections, period)
        res = sampler.run(args.seconds, spec.measured, scenario.load(ROOT / "examples" / "janus" / "table2.toml"),
                          realtime=True)
        print(res.pacing.summary())


if __name__ == "__main__":
    main()
