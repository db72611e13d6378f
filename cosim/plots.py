"""What the drives did, per joint, beside the positions: the motor torque at the joint, the
armature current and the voltage applied, each joint's row named by its URDF name (the system
file's `joints`). `cosim system` records them (plant.tau_motor[i], plant.current[i],
plant.voltage[i]); `cosim plot RUN` draws them from a run's results.csv into drives.png."""
from __future__ import annotations

import re
from pathlib import Path

#: the recorded signals drawn, their axis labels
DRIVE_SIGNALS = (("tau_motor", "torque (N.m)"), ("current", "current (A)"), ("voltage", "voltage (V)"))


def drive_columns(names: list[str]) -> dict[int, dict[str, str]]:
    """joint (1-based) -> signal -> the results' column of it, for the DRIVE_SIGNALS recorded."""
    out: dict[int, dict[str, str]] = {}
    for name in names:
        m = re.fullmatch(r"\w+\.(\w+)\[(\d+)\]", name)
        if m and m.group(1) in dict(DRIVE_SIGNALS):
            out.setdefault(int(m.group(2)), {})[m.group(1)] = name
    return dict(sorted(out.items()))


def plot_drives(results, joints: list[str], path: str | Path, title: str = "") -> list[str]:
    """One row per joint, one column per drive signal; returns the rows' labels (none drawn:
    nothing recorded)."""
    columns = drive_columns(results.names)
    if not columns:
        return []
    import matplotlib
    matplotlib.use("Agg")  # files only, no screen needed
    import matplotlib.pyplot as plt
    n = len(columns)
    fig, axes = plt.subplots(n, len(DRIVE_SIGNALS), figsize=(12, 2.2 * n + 0.6), sharex=True, squeeze=False)
    labels = []
    for row, (j, found) in zip(axes, columns.items()):
        label = joints[j - 1] if j <= len(joints) else f"joint {j}"
        labels.append(label)
        for ax, (signal, unit) in zip(row, DRIVE_SIGNALS):
            if signal in found:
                ax.plot(results.time, results[found[signal]], lw=1)
            ax.set_ylabel(f"{label}\n{unit}" if ax is row[0] else unit, fontsize=8)
            ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(title or "Drives")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return labels
