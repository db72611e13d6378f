"""What a real-time run asks of the host: SCHED_FIFO and locked memory where permitted, and
the CPU steal of a virtual machine over the run, reported beside the jitter (on a shared host
the tails of any loop follow it)."""
from __future__ import annotations

import ctypes
import os

MCL_CURRENT, MCL_FUTURE = 1, 2


def rt_priority(priority: int) -> str | None:
    """SCHED_FIFO at this priority and mlockall; None if done, else why not (a sentence)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as e:
        return f"SCHED_FIFO {priority} refused ({e}): running at normal priority"
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        return f"mlockall refused ({os.strerror(ctypes.get_errno())}): memory may be paged"
    return None


def cpu_times() -> list[int] | None:
    """The host's aggregate CPU times from /proc/stat (user nice system idle iowait irq
    softirq steal ...), or None where there is none."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return None
    return [int(x) for x in fields[1:]] if fields and fields[0] == "cpu" else None


def steal_fraction(before: list[int] | None, after: list[int] | None) -> float | None:
    """The share of CPU time the hypervisor gave to others between two cpu_times()."""
    if not before or not after or len(before) < 8:
        return None
    delta = [b - a for a, b in zip(before, after)]
    total = sum(delta[:8])
    return delta[7] / total if total > 0 else 0.0
