"""Peak memory of long runs: `cosim run` of the Janus PID system (Table 2, then holding its last
pose) at a 1 ms period for each of several stop times, each in a child process whose peak resident set size the
kernel reports at its exit (wait4's ru_maxrss). A recorder that keeps its history in memory
grows with the run; one that streams its rows to disk through a bounded buffer stays flat
(the target: the same peak within 10 % for 1 and 60 minutes).

    python benchmarks/memory.py --fmus out/fmus                  # 60 s and 3600 s
    python benchmarks/memory.py --fmus out/fmus --minutes 1 10 60
    python benchmarks/memory.py --fmus out/fmus --format parquet  # results.parquet instead

Run it alone on the machine: it takes as long as the runs (an hour of 1 ms samples takes a few
minutes here)."""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

from cosim.cli.common import Parser

ROOT = Path(__file__).resolve().parent.parent
JANUS = ROOT / "examples" / "janus"


def system_at_1ms(fmus: Path, folder: Path) -> Path:
    """pid.toml with a 1 ms period (the Sampler's and the SensorMux's) and its FMUs from fmus."""
    text = (JANUS / "pid.toml").read_text().replace("period = 0.01", "period = 0.001")
    text = text.replace("SamplePeriod = 0.01", "SamplePeriod = 0.001")
    text = text.replace('fmu_dir = "../../out/fmus"', f'fmu_dir = "{fmus.resolve()}"')
    path = folder / "pid-1ms.toml"
    path.write_text(text)
    return path


def peak_rss_mib(system: Path, seconds: float, out: Path, fmt: str = "csv") -> float:
    """The peak RSS of one `cosim run` to `seconds`, in MiB."""
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", "run", str(system), "--scenario",
                             str(JANUS / "table2.toml"), "--stop-time", f"{seconds:g}", "--out", str(out),
                             "--format", fmt],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=out.parent)
    _, status, usage = os.wait4(proc.pid, 0)
    err = proc.stderr.read().decode()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"cosim run to {seconds:g} s failed: {err}")
    return usage.ru_maxrss / 1024  # kB on Linux


def main(argv=None) -> int:
    p = Parser(description=__doc__.split("\n")[0])
    p.add_argument("--fmus", required=True, help="the folder of `cosim build --robot examples/janus/janus.urdf`")
    p.add_argument("--minutes", type=float, nargs="+", default=[1, 60], help="stop times (default 1 60)")
    p.add_argument("--format", choices=["csv", "parquet"], default="csv", help="the results' format")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="cosim-memory-") as tmp:
        folder = Path(tmp)
        system = system_at_1ms(Path(args.fmus), folder)
        peaks = []
        print("| run | samples at 1 ms | peak RSS (MiB) | against the first |")
        print("| --- | --- | --- | --- |")
        for minutes in args.minutes:
            peak = peak_rss_mib(system, minutes * 60, folder / f"run-{minutes:g}", args.format)
            peaks.append(peak)
            print(f"| {minutes:g} min | {int(minutes * 60000) + 1} | {peak:.0f} | {peak / peaks[0]:.2f} |",
                  flush=True)
    flat = max(peaks) <= 1.1 * min(peaks)
    print("flat within 10 %" if flat else "grows with the run length")
    return 0 if flat else 1


if __name__ == "__main__":
    sys.exit(main())
