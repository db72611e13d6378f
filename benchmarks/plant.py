"""The Plant FMU of one URDF stepped alone (generic drives, the default start pose, no input),
for an instruction counter: the Plant's cost without the rest of the loop, on a machine where
wall-clock times mean little.

    python benchmarks/plant.py ROBOT.urdf OUT [SECONDS]       # builds OUT/Plant_fmi2.fmu once
    valgrind --tool=callgrind --collect-atstart=no --toggle-collect=fmi2DoStep \\
        python benchmarks/plant.py ROBOT.urdf OUT 0.3          # instructions of 31 steps
"""
from __future__ import annotations

import sys
from pathlib import Path

from cosim import build, master, robot
from cosim.fmu import FMU


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (2, 3):
        print(__doc__, file=sys.stderr)
        return 2
    r = robot.load(argv[0], generic=True)
    out = Path(argv[1])
    if not (out / "Plant_fmi2.fmu").exists():
        build.build([build.Request("Plant", r.n, r.starts("Plant"))], out, (2,))
    if len(argv) == 3:
        start = {f"InitialPos[{i}]": q for i, q in enumerate(robot.start_pose(r), start=1)}
        plant = FMU(out / "Plant_fmi2.fmu").instantiate("plant", start)
        master.Sampler({"plant": plant}, [], 0.01).run(float(argv[2]), [("plant", "q[1]")])
    return 0


if __name__ == "__main__":
    sys.exit(main())
