"""The comparison plots of `rig model reproduce`: θ2, θ3 over θ1 for both designs, and the end poses drawn like the
paper's Figs. 3-5 (links, constraint links, the target pose, the smallest cylinder)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rig.model import Design, cylinder_from_angles, forward, target_tip
from rig.model._kinematics import e


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_angles(designs: list[Design], path: Path, theta1_to_deg: float = 37.0) -> Path:
    """θ2 and θ3 against θ1 for each design."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    th = np.radians(np.linspace(0.0, theta1_to_deg, 200))
    for design, style in zip(designs, ("-", "--", ":", "-.")):
        pose = forward(design, th)
        _, t2, t3 = pose.degrees()
        ax.plot(np.degrees(th), t2, "C0" + style, label=f"θ2 {design.name}")
        ax.plot(np.degrees(th), t3, "C3" + style, label=f"θ3 {design.name}")
    ax.axhline(designs[0].target_theta2, color="C0", lw=0.6, alpha=0.5)
    ax.axhline(designs[0].target_theta3, color="C3", lw=0.6, alpha=0.5)
    ax.set_xlabel("θ1 (deg)")
    ax.set_ylabel("absolute link angle (deg, flexion positive)")
    ax.set_title("Joint angles over the stroke (thin lines: HUST end-pose target)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_end_pose(design: Design, path: Path) -> Path:
    """The linkage at its end pose with the target pose and the smallest cylinder (cf. the paper's Figs. 3-5)."""
    plt = _pyplot()
    t1 = math.radians(design.theta1_end)
    pose = forward(design, t1)
    p = {k: v.reshape(2) for k, v in pose.points.items()}
    fig, ax = plt.subplots(figsize=(6, 5), dpi=120)
    chain = np.array([p["J1"], p["J2"], p["J3"], p["TIP"]])
    ax.plot(chain[:, 0], chain[:, 1], "-o", color="k", lw=3, label="links 1-3")
    for a, b, name in (("C1A", "C1B", "c1"), ("C2A", "C2B", "c2")):
        ax.plot([p[a][0], p[b][0]], [p[a][1], p[b][1]], "-o", color="C1", lw=2, ms=4)
        ax.annotate(name, (p[a] + p[b]) / 2, fontsize=8, color="C1")
    ax.plot([p["C1A"][0], p["J1"][0]], [p["C1A"][1], p["J1"][1]], ":", color="C1", lw=1)
    ax.plot([p["C1B"][0], p["J2"][0]], [p["C1B"][1], p["J2"][1]], ":", color="C1", lw=1)
    ax.plot([p["C2A"][0], p["J2"][0]], [p["C2A"][1], p["J2"][1]], ":", color="C1", lw=1)
    ax.plot([p["C2B"][0], p["J3"][0]], [p["C2B"][1], p["J3"][1]], ":", color="C1", lw=1)
    # Target pose (HUST lateral grasp).
    j3t = p["J2"] + design.l2 * e(math.radians(design.target_theta2))
    tgt = np.array([p["J2"], j3t, target_tip(design)])
    ax.plot(tgt[:, 0], tgt[:, 1], "--", color="C2", lw=1.5, label="target end pose")
    d, c = cylinder_from_angles(float(pose.theta1), float(pose.theta2), float(pose.theta3),
                                design.l1, design.l2, design.l3)
    if math.isfinite(d):
        ax.add_patch(plt.Circle(c, d / 2, fill=False, color="C0", lw=1.2, label=f"cylinder Ø {d:.1f} mm"))
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm, towards flexion)")
    th = pose.degrees()
    ax.set_title(f"{design.name} at θ1 = {design.theta1_end:g}°: θ2 = {float(th[1]):.1f}°, θ3 = {float(th[2]):.1f}°",
                 fontsize=10)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_figures(optimized: Design, original: Design, out_dir: Path) -> list[Path]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return [plot_angles([optimized, original], out_dir / "angles.png"),
            plot_end_pose(optimized, out_dir / f"end_pose_{optimized.name}.png"),
            plot_end_pose(original, out_dir / f"end_pose_{original.name}.png")]
