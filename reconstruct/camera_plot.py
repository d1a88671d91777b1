"""The reconstruction figure (cameras.png): initial and optimised cameras on the same axes.

A 3D view and a top view (x-y, the model's horizontal plane when it is gravity-up), both with
the landmarks as grey dots, the initial cameras (the pose priors, or the incremental engine's
poses before the final adjustment) as orange rings with their optical axes dashed, and the
optimised cameras as blue dots with their optical axes solid, one legend naming the counts. The
box holds every camera and the 2-98 % range of the landmarks on each axis.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from rig.core.atomic import atomic_write_with

INITIAL, OPTIMISED = "tab:orange", "tab:blue"


def _box(centres: np.ndarray, points: np.ndarray, size_m: float) -> tuple[np.ndarray, np.ndarray]:
    extent = np.vstack([centres] + ([np.percentile(points, [2, 98], axis=0)] if points.shape[0] else []))
    if not extent.shape[0]:
        return -np.ones(3), np.ones(3)
    lo, hi = extent.min(axis=0), extent.max(axis=0)
    pad = 0.05 * float(np.max(hi - lo)) + size_m
    return lo - pad, hi + pad


def _cameras(ax, T: np.ndarray, size_m: float, colour: str, dims: int, initial: bool, label: str) -> None:
    """Camera centres and optical axes (camera z) of the (K, 4, 4) world_T_cam `T`."""
    if not T.shape[0]:
        return
    centres, axes = T[:, :3, 3], T[:, :3, 2]
    ends = centres + size_m * axes
    style = dict(facecolors="none", edgecolors=colour, s=28, linewidths=1.2) if initial else dict(color=colour, s=14)
    ax.scatter(*centres[:, :dims].T, label=label, zorder=3, **style)
    segs = np.stack([centres[:, :dims], ends[:, :dims]], axis=1)
    if dims == 3:
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        ax.add_collection3d(Line3DCollection(segs, colors=colour, linewidths=0.9, linestyles="--" if initial else "-"))
    else:
        from matplotlib.collections import LineCollection

        ax.add_collection(LineCollection(segs, colors=colour, linewidths=0.9, linestyles="--" if initial else "-"))


def plot_before_after(before: list[np.ndarray], after: list[np.ndarray], points: np.ndarray, path: str | Path,
                      frame: str | None = None) -> Path:
    """Write cameras.png: (4, 4) world_T_cam `before` and `after` and (P, 3) landmarks `points`
    on shared axes; `frame` (e.g. "gravity-up") goes into the title."""
    from matplotlib import pyplot as plt

    B = np.asarray(before, dtype=np.float64).reshape(-1, 4, 4)
    A = np.asarray(after, dtype=np.float64).reshape(-1, 4, 4)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    centres = np.vstack([A[:, :3, 3], B[:, :3, 3]])
    span = float(np.ptp(centres, axis=0).max()) if centres.shape[0] > 1 else 1.0
    size_m = 0.08 * span if span > 0 else 0.05
    lo, hi = _box(centres, points, size_m)
    shown = points[np.all((points >= lo) & (points <= hi), axis=1)]
    fig = plt.figure(figsize=(14, 6.5))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    for ax, dims in ((ax3, 3), (ax2, 2)):
        if shown.shape[0]:
            ax.scatter(*shown[:, :dims].T, s=0.6, c="0.55", label=f"landmarks ({points.shape[0]})",
                       **({"depthshade": False} if dims == 3 else {}))
        _cameras(ax, B, size_m, INITIAL, dims, True, f"initial cameras ({B.shape[0]})")
        _cameras(ax, A, size_m, OPTIMISED, dims, False, f"optimised cameras ({A.shape[0]})")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    ax3.set_zlim(lo[2], hi[2])
    ax3.set_zlabel("z [m]")
    ax3.set_box_aspect(tuple(np.maximum(hi - lo, 1e-9)))  # metres look like metres on every axis
    ax3.set_title("3D view (ticks: optical axes)")
    ax2.set_aspect("equal", adjustable="box")
    ax2.grid(True, linewidth=0.3)
    ax2.set_title("top view (x-y)")
    if ax2.get_legend_handles_labels()[0]:  # an empty model draws nothing to name
        ax2.legend(loc="best", fontsize=9, markerscale=2)
    fig.suptitle("cameras before and after the bundle adjustment" + (f" ({frame} frame)" if frame else ""))
    # fixed margins: tight_layout measures by drawing the whole figure once more before the save
    fig.subplots_adjust(left=0.03, right=0.98, bottom=0.08, top=0.9, wspace=0.12)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        atomic_write_with(path, partial(fig.savefig, format="png", dpi=110))
    finally:
        plt.close(fig)
    return path
