"""The HIL cycle against emulated cards on python-can's virtual bus, paced in real time: per
cycle the time from the first sensor request to the last reply, the gateway's own encode and
decode, the bits on the 1 Mbit/s wire and the bus load, for 2 cards (Janus) and 7 (the arm),
at 10 ms and 1 ms; beside the paper's 724 us for two joints (sensorRead about 259 us and
motorSet about 75 us per card). Medians over the run; the host's CPU steal beside them. The
replies' latency is mostly the emulator's (a Python thread on the other side of the virtual
bus), not the gateway's; a run stops at the first reply later than 0.9 periods, as HIL must.

    python benchmarks/hil.py [--seconds 3]
"""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

# run as a script, this file's folder comes first on the path and its name would hide the package
sys.path = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from cosim.fmi import build  # noqa: E402
from cosim.core import master
from cosim.robot import urdf as robot
from cosim.core.fmu import FMU  # noqa: E402
from hil import CardEmulator, Gateway  # noqa: E402
from hil.protocol import frame_bits  # noqa: E402
from cosim.core.measures import cpu_times, steal_fraction  # noqa: E402
from cosim.cli.common import Parser  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
DEADLINE = 0.9  # of the period: at 1 ms the emulator's own Python latency needs most of it
ROBOTS = {"Janus (2 cards)": ROOT / "examples/janus/janus.urdf", "arm (7 cards)": ROOT / "examples/arm7/arm7.urdf"}


def measure(urdf: Path, fmus: Path, period: float, seconds: float, channel: str) -> dict:
    gw = Gateway("plant", str(urdf), interface="virtual", channel=channel, deadline=DEADLINE)
    emulator = CardEmulator(FMU(fmus / "Plant_fmi2.fmu").instantiate("cards"), gw.protocol, period,
                            dict(interface="virtual", channel=channel))
    record = [("plant", f"encoder[{j}]") for j in range(1, gw.n + 1)]
    cpu = cpu_times()
    with emulator:
        try:
            res = master.Sampler({"plant": gw}, [], period).run(seconds, record, realtime=True)
            failure = None
        except master.RunError as e:
            res, failure = e.results, str(e)
    st = gw.stats
    if not st.reply:
        st.reply, st.codec = [np.nan], [np.nan]
    per_card_bits = frame_bits(1) + frame_bits(6) + frame_bits(2)  # request, reply, voltage
    return {"samples": len(res), "failure": failure, "reply_us": np.median(st.reply) * 1e6,
            "reply_p99_us": np.percentile(st.reply, 99) * 1e6,
            "codec_us_per_card": np.median(st.codec) * 1e6 / gw.n,
            "wire_us": gw.n * per_card_bits, "load_pct": gw.n * per_card_bits / (1e6 * period) * 100,
            "overruns": res.pacing.overruns if res.pacing else None,
            "steal_pct": 100 * (steal_fraction(cpu, cpu_times()) or 0.0)}


def main(argv=None) -> int:
    ap = Parser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, urdf in ROBOTS.items():
            data = robot.load(urdf)
            fmus = Path(tmp) / urdf.stem
            build.build([build.Request("Plant", data.n, data.starts("Plant"))], fmus, (2,))
            for period in (0.01, 0.001):
                r = measure(urdf, fmus, period, args.seconds, f"bench-{urdf.stem}-{period}")
                rows.append((label, period, r))
    print("| cards | period | request -> last reply p50 (p99) | gateway encode+decode per card | "
          "wire time per cycle at 1 Mbit/s | bus load | overruns | host steal |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, period, r in rows:
        note = f" (stopped: {r['failure']})" if r["failure"] else ""
        print(f"| {label} | {period * 1e3:g} ms | {r['reply_us']:.0f} us ({r['reply_p99_us']:.0f} us) | "
              f"{r['codec_us_per_card']:.1f} us | {r['wire_us']:.0f} us | {r['load_pct']:.0f} % | "
              f"{r['overruns']} of {r['samples']}{note} | {r['steal_pct']:.1f} % |")
    print("| paper, Janus (2 AIC cards, real bus) | 10 ms | 724 us for the whole cycle | | | | | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
