"""robocosim: FMI co-simulation of component-based robot control."""
