"""What a real-time run asks of the host: cosim's (cosim.core.realtime), which `hil run` and
`cosim run --realtime` share, with the same messages where the system refuses."""
from __future__ import annotations

from cosim.core.realtime import MCL_CURRENT, MCL_FUTURE, pin_cpu, rt_priority

__all__ = ["MCL_CURRENT", "MCL_FUTURE", "pin_cpu", "rt_priority"]
