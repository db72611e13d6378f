"""robocosim: FMI co-simulation of component-based robot control."""
from .studies import sweep

__all__ = ["sweep"]
