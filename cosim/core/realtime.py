"""What a real-time run asks of the host: SCHED_FIFO and locked memory, one CPU, where
permitted (`cosim run --realtime` and `hil run` alike). Each says why not in a sentence; the
run goes on without it. (The CPU steal of a virtual machine over the run, reported beside the
lateness, is cosim.core.measures's.)"""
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


def usable_cpus() -> set[int] | None:
    """The CPUs this process may run on, or None where the system does not say."""
    try:
        return set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None


def pin_cpu(cpu: int) -> str | None:
    """This process (its threads to come) on CPU `cpu` alone; None if done, else why not."""
    try:
        os.sched_setaffinity(0, {cpu})
    except (AttributeError, OSError) as e:
        return f"CPU {cpu} refused ({e}): running on any CPU"
    return None
