"""The figures of a run, drawn from its results in memory or in a file of any length (each
curve decimated: results.decimated): the paper's Fig. 19 (desired and measured positions) and
Fig. 21 (errors), and what the drives did per joint: the motor torque at the joint, the
armature current and the voltage applied, each joint's row named by its URDF name (the system
file's `joints`). `cosim system` records them (plant.tau_motor[i], plant.current[i],
plant.voltage[i]); `cosim plot RUN` draws them from a run's results into drives.png."""
from __future__ import annotations

import re
from pathlib import Path

from .results import decimated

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
    plt = pyplot()
    n = len(columns)
    fig, axes = plt.subplots(n, len(DRIVE_SIGNALS), figsize=(12, 2.2 * n + 0.6), sharex=True, squeeze=False)
    labels = []
    for row, (j, found) in zip(axes, columns.items()):
        label = joints[j - 1] if j <= len(joints) else f"joint {j}"
        labels.append(label)
        drawn = [s for s, _ in DRIVE_SIGNALS if s in found]
        t, y = decimated(results, [found[s] for s in drawn])
        for ax, (signal, unit) in zip(row, DRIVE_SIGNALS):
            if signal in found:
                ax.plot(t, y[:, drawn.index(signal)], lw=1)
            ax.set_ylabel(f"{label}\n{unit}" if ax is row[0] else unit, fontsize=8)
            ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(title or "Drives")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return labels


def pyplot():
    import matplotlib
    matplotlib.use("Agg")  # files only, no screen needed
    import matplotlib.pyplot as plt
    return plt


def plot_positions(results, desired, measured, path, title="", joints=()):
    """Fig. 19: desired and measured position of each joint (named as in the URDF, if given)."""
    plt = pyplot()
    n = len(desired)
    t, y = decimated(results, list(desired) + list(measured))
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.6 * n), sharex=True, squeeze=False)
    for j, (d, m, ax) in enumerate(zip(desired, measured, axes[:, 0]), start=1):
        ax.plot(t, y[:, j - 1], "--", label=f"desired ({d})")
        ax.plot(t, y[:, n + j - 1], label=f"measured ({m})")
        ax.set_ylabel(f"{joints[j - 1] if j <= len(joints) else f'joint {j}'} (rad)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title or "Position")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_errors(runs: list[tuple], path, title="Position error"):
    """Fig. 21: position error desired - measured of each joint, for one or more runs."""
    plt = pyplot()
    n = max(len(d) for _, _, d, _ in runs)
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.6 * n), sharex=True, squeeze=False)
    for label, results, desired, measured in runs:
        k = len(desired)
        t, e = decimated(results, list(desired) + list(measured), lambda y, k=k: y[:, :k] - y[:, k:])
        for j in range(k):
            axes[j, 0].plot(t, e[:, j], label=label, lw=1)
    for j in range(n):
        axes[j, 0].set_ylabel(f"joint {j + 1} (rad)")
        axes[j, 0].grid(True, alpha=0.3)
        axes[j, 0].legend(loc="best", fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
