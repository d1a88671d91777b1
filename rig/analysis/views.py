"""PNG pictures of the analysis (matplotlib, file-only Agg backend; written atomically): rendered
views of a plant's points, the top-down grass map, growth curves, and image thumbnails.

Each figure is drawn into memory and written through `rig.core.atomic`, so a report never links
half a picture.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from rig.core.atomic import atomic_write_bytes


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    return plt


def _save(fig, path: Path, dpi: int = 100) -> Path:
    plt = _pyplot()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


def plant_views_png(path: Path, points: np.ndarray, colors_rgb: np.ndarray, length_unit: str, title: str,
                    max_points: int = 20000) -> Path:
    """Top-down (x, y) and side (x, z) views of (M, 3) tray-frame points in their own colours."""
    plt = _pyplot()
    if points.shape[0] > max_points:
        keep = np.random.default_rng(0).choice(points.shape[0], max_points, replace=False)
        points, colors_rgb = points[keep], colors_rgb[keep]
    fig, axes = plt.subplots(1, 2, figsize=(8, 4))
    c = colors_rgb / 255.0
    order = np.argsort(points[:, 2]) if points.shape[0] else np.zeros(0, np.int64)  # highest drawn last
    for ax, (i, j), name in zip(axes, ((0, 1), (0, 2)), ("top-down", "side")):
        if points.shape[0]:
            ax.scatter(points[order, i], points[order, j], c=c[order], s=4, linewidths=0)
        else:
            ax.text(0.5, 0.5, "no plant points", ha="center", va="center", transform=ax.transAxes)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(f"x [{length_unit}]")
        ax.set_ylabel(f"{'y' if j == 1 else 'height'} [{length_unit}]")
        ax.set_title(name)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def grass_map_png(path: Path, cells, length_unit: str, title: str, max_cells: int = 120) -> Path:
    """Top-down map in the ground plane from the analysis's `cells` (`GroundCells` or None): per
    map cell (blocks of the analysis's cells, at most `max_cells` across), the share of its grass
    area that is properly cut (green = cut, red = long), grey where the ground is not grass,
    white where the reconstruction has no points."""
    plt = _pyplot()
    from matplotlib.colors import ListedColormap

    fig, ax = plt.subplots(figsize=(8, 6.5))
    if cells is None or not (cells.state >= 0).any():
        ax.text(0.5, 0.5, "no ground plane: no map", ha="center", va="center", transform=ax.transAxes)
        ax.set_title(title)
        return _save(fig, path)
    state = cells.state
    f = max(1, int(np.ceil(max(state.shape) / max_cells)))
    shape = (-(-state.shape[0] // f), -(-state.shape[1] // f))
    pad = np.full((shape[0] * f, shape[1] * f), -1, np.int8)
    pad[:state.shape[0], :state.shape[1]] = state
    blocks = pad.reshape(shape[0], f, shape[1], f)
    grass = (blocks >= 1).sum(axis=(1, 3))
    cut = (blocks == 2).sum(axis=(1, 3))
    covered = (blocks >= 0).sum(axis=(1, 3))
    share = np.where(grass > 0, cut / np.maximum(grass, 1), np.nan)
    other = np.where((covered > 0) & (grass == 0), 1.0, np.nan)
    x0, y0 = cells.origin_xy
    size = cells.cell_size * f
    extent = (x0, x0 + shape[0] * size, y0, y0 + shape[1] * size)
    ax.imshow(other.T, origin="lower", extent=extent, cmap=ListedColormap(["0.75"]), vmin=0, vmax=1)
    im = ax.imshow(share.T, origin="lower", extent=extent, cmap="RdYlGn", vmin=0.0, vmax=1.0)
    fig.colorbar(im, ax=ax, label="share of the grass area properly cut", shrink=0.8)
    ax.set_xlabel(f"along the ground plane [{length_unit}]")
    ax.set_ylabel(f"across [{length_unit}]")
    ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def growth_png(path: Path, series: dict[str, list[tuple]], metric_names: tuple[str, ...], units: dict[str, str],
               title: str) -> Path:
    """One panel per metric: value against night for each plant. series: plant id -> list of
    (night date, {metric: value or None})."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(metric_names), 1, figsize=(8, 2.6 * len(metric_names)), sharex=True, squeeze=False)
    for ax, name in zip(axes[:, 0], metric_names):
        for plant, rows in series.items():
            pts = [(d, v[name]) for d, v in rows if v.get(name) is not None]
            if pts:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=plant)
        ax.set_ylabel(f"{name.replace('_', ' ')} [{units.get(name, '')}]")
        ax.grid(alpha=0.3)
        if series and ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    axes[0, 0].set_title(title)
    nights = sorted({d for rows in series.values() for d, _ in rows})
    if 0 < len(nights) <= 14:  # one tick per night, dates only (the automatic locator adds hours)
        axes[-1, 0].set_xticks(nights, [d.isoformat() for d in nights])
    axes[-1, 0].set_xlabel("night")
    fig.autofmt_xdate()
    fig.tight_layout()
    return _save(fig, path)


def thumbnail_jpg(path: Path, image_path: Path, max_px: int = 320) -> Path | None:
    """A downscaled JPEG of `image_path` (None when it cannot be read)."""
    import cv2

    img = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
    if img is None:
        return None
    s = max_px / max(img.shape[:2])
    if s < 1:
        img = cv2.resize(img, (int(round(img.shape[1] * s)), int(round(img.shape[0] * s))), interpolation=cv2.INTER_AREA)
    ok, data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        return None
    atomic_write_bytes(path, data.tobytes())
    return Path(path)
