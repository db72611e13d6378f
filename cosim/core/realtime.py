"""What a real-time run asks of the host: SCHED_FIFO and locked memory, one CPU, where
permitted (`cosim run --realtime` and `hil run` alike). Each says why not in a sentence; the
run goes on without it. On Linux the scheduling policy and the affinity are a thread's: each
applies to the calling thread and the threads it starts after (the compiled cycle's thread
takes them for itself, RealTime, and leaves the main thread, which hands rows to the results
sink, as it was). (The CPU steal of a virtual machine over the run, reported beside the
lateness, is cosim.core.measures's.)"""
from __future__ import annotations

import ctypes
import os

MCL_CURRENT, MCL_FUTURE = 1, 2


def fifo(priority: int) -> str | None:
    """SCHED_FIFO at this priority for the calling thread; None if done, else why not."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as e:
        return f"SCHED_FIFO {priority} refused ({e}): running at normal priority"
    return None


def lock_memory() -> str | None:
    """mlockall: the process's pages, now and to come, kept in memory; None if done, else why not."""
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
    """The calling thread (and the threads it starts after) on CPU `cpu` alone; None if done,
    else why not."""
    try:
        os.sched_setaffinity(0, {cpu})
    except (AttributeError, OSError) as e:
        return f"CPU {cpu} refused ({e}): running on any CPU"
    return None


def bad_request(priority: int | None, cpu: int | None) -> str | None:
    """Why --rt-priority priority and --cpu cpu cannot be asked for at all here, or None: a
    SCHED_FIFO priority is 1 to 99, and the CPU one this process may run on."""
    if priority is not None and not 1 <= priority <= 99:
        return f"--rt-priority {priority}: SCHED_FIFO priorities are 1 to 99"
    cpus = usable_cpus()
    if cpu is not None and cpus is not None and cpu not in cpus:
        return f"--cpu {cpu}: this process may run on CPU {', '.join(map(str, sorted(cpus)))}"
    return None


class RealTime:
    """A paced run's --rt-priority and --cpu, for the thread that runs its samples: apply()
    from that thread. What the system refuses is said once (to `say`, a sentence each), the
    first time; a later thread of the same run is refused the same silently."""

    def __init__(self, priority: int | None = None, cpu: int | None = None, say=None):
        self.priority, self.cpu, self.say = priority, cpu, say
        self.refused: list[str] | None = None  # None: not applied yet

    def apply(self) -> list[str]:
        """The calling thread on the CPU and at the priority asked for, the memory locked the
        first time (it stays locked: locking again costs milliseconds between two samples);
        what was refused."""
        first = self.refused is None
        cpu = pin_cpu(self.cpu) if self.cpu is not None else None
        priority = fifo(self.priority) if self.priority is not None else None
        memory = lock_memory() if first and self.priority is not None else None  # whether FIFO was or not
        refused = [why for why in (cpu, priority, memory) if why]
        if first and self.say is not None:
            for why in refused:
                self.say(why)
        self.refused = refused
        return refused
