"""The plan preview PNG of `rig plan show`: where every shot is and in which order they are taken.

Two views of the same shots: a 3D view and a top view (x-y), each with the camera path drawn in
execution order as a gradient (dark = first shot, bright = last) and a colour bar, every stack's
number at its first shot, each shot's optical axis as a short tick, unreachable shots as red
crosses and the plant as a green star. circle15deg and zigzag differ at a glance: zigzag's path
runs alternately up and down the stacks.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from rig.core.atomic import atomic_write_bytes


def _draw(ax, summaries, three_d: bool, cmap) -> None:
    """The shots of `summaries` on `ax` (x-y only unless `three_d`). The path segments and the
    optical-axis ticks are one line collection each, the shots one scatter per kind: drawn as an
    artist per segment and per shot, a 120-shot plan took 7 s of the preview's 9."""
    from matplotlib.collections import LineCollection
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    dims = 3 if three_d else 2
    lines, add = (Line3DCollection, ax.add_collection3d) if three_d else (LineCollection, ax.add_collection)
    for summary in summaries:
        checks = summary.checks
        centres = np.array([c.shot.camera_centre_m for c in checks], dtype=np.float64).reshape(-1, 3)
        targets = np.array([c.shot.target_m for c in checks], dtype=np.float64).reshape(-1, 3)
        order = np.linspace(0.0, 1.0, len(checks)) if len(checks) > 1 else np.zeros(len(checks))
        if len(checks) > 1:  # the path in shot order, coloured by progress
            add(lines(np.stack([centres[:-1, :dims], centres[1:, :dims]], axis=1), colors=cmap(order[:-1]),
                      linewidths=1.2))
        ok = np.array([c.reachable for c in checks], dtype=bool)
        if ok.any():
            axis = targets[ok] - centres[ok]
            tips = centres[ok] + axis / np.linalg.norm(axis, axis=1, keepdims=True) * 0.035
            ax.scatter(*centres[ok, :dims].T, color=cmap(order[ok]), s=10, zorder=3)
            add(lines(np.stack([centres[ok, :dims], tips[:, :dims]], axis=1), colors=cmap(order[ok]), linewidths=0.6,
                      alpha=0.7))
        if not ok.all():
            ax.scatter(*centres[~ok, :dims].T, color="red", marker="x", s=30, zorder=4)
        firsts = [c for c in checks if c.shot.shot_in_stack == 0]
        step = max(1, len(firsts) // 12)  # at most ~12 labels per plant: readable
        for c in firsts[::step]:
            ax.text(*c.shot.camera_centre_m[:dims], f" {c.shot.stack}", fontsize=7, color="black")
        plant = summary.plan.shots[0].target_m.copy()
        plant[2] = 0
        ax.scatter(*plant[:dims], color="tab:green", marker="*", s=120, zorder=5)
        ax.text(*plant[:dims], f"  {summary.plan.plant_id}", fontsize=8, color="tab:green")


def _draw_heights(ax, summaries, cmap) -> None:
    """Camera height against shot index: the order within and across stacks (circle15deg a
    sawtooth, bottom to top every stack; zigzag a triangle wave)."""
    for summary in summaries:
        idx = np.array([c.shot.index for c in summary.checks])
        z = np.array([c.shot.camera_centre_m[2] for c in summary.checks])
        ax.plot(idx, z, color="0.6", linewidth=0.8)
        ax.scatter(idx, z, c=idx, cmap=cmap, s=10, zorder=3)
        bad = [c for c in summary.checks if not c.reachable]
        if bad:
            ax.scatter([c.shot.index for c in bad], [c.shot.camera_centre_m[2] for c in bad], color="red", marker="x", s=30)
    ax.set_xlabel("shot index (execution order)")
    ax.set_ylabel("camera height z (m)")
    ax.set_title("height by shot: the order within each stack")
    ax.grid(True, linewidth=0.3)


def write_plan_png(summaries, path: str | Path) -> Path:
    """Write the plan preview of `summaries` (`capture.dryrun.PlanSummary`) to `path` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    cmap = plt.get_cmap("viridis")
    fig = plt.figure(figsize=(16, 5.5))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    ax2 = fig.add_subplot(1, 3, 2)
    axh = fig.add_subplot(1, 3, 3)
    _draw_heights(axh, summaries, cmap)
    _draw(ax3, summaries, True, cmap)
    _draw(ax2, summaries, False, cmap)
    pts = np.array([c.shot.camera_centre_m for s in summaries for c in s.checks])
    span = np.maximum(np.ptp(np.vstack([pts, pts.min(axis=0) * [1, 1, 0]]), axis=0), 0.05)
    ax3.set_box_aspect(tuple(span))  # metres look like metres on every axis
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.set_title("3D view")
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set_xlabel("x (m)")
    ax2.set_ylabel("y (m)")
    ax2.set_title("top view (numbers: stack, at its first shot)")
    ax2.grid(True, linewidth=0.3)
    n_bad = sum(len(s.checks) - s.n_reachable for s in summaries)
    handles = [Line2D([], [], color=cmap(0.0), marker="o", linestyle="-", label="first shots"),
               Line2D([], [], color=cmap(1.0), marker="o", linestyle="-", label="last shots"),
               Line2D([], [], color="red", marker="x", linestyle="", label=f"unreachable ({n_bad})"),
               Line2D([], [], color="tab:green", marker="*", linestyle="", markersize=10, label="plant")]
    ax2.legend(handles=handles, loc="upper right", fontsize=8)
    n_shots = max(len(s.checks) for s in summaries)
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, n_shots - 1))
    fig.colorbar(sm, ax=ax2, label="shot order (index)", shrink=0.85)
    names = ", ".join(sorted({s.plan.params.name for s in summaries}))
    fig.suptitle(f"plan {names}: {sum(len(s.checks) for s in summaries)} shots, path in shot order")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())
    return path
