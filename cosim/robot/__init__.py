"""Robots: URDF models and their drives (urdf), generation of a robot's system files (generate),
trajectory files in the Generator's place (trajectory), and the analysis of a joint's control
loop (analyze). Above the core and the files."""
