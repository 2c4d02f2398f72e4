"""Figures of a localisation run (matplotlib, Agg canvas: no display, no global pyplot state).

Positions in metres in the global frame, times in seconds.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

# One colour per backend, stable across figures.
_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive",
            "tab:cyan", "tab:gray", "black", "gold")
# Line styles cycle too, so that backends with identical results (a smoother and its batch reference)
# stay visible on top of each other.
_STYLES = ("-", "--", "-.", ":")
_MARKERS = ("x", "+", "D", "s", "^", "v", "o", "P", "<", ">", "h", "X")


#: The fewest values drawn as a box by :func:`plot_boxes`; fewer are drawn as points.
MIN_BOX_VALUES = 5


def new_figure(width: float = 6.4, height: float = 4.8) -> Any:
    """A matplotlib Figure on its own Agg canvas (no pyplot state), ``width`` x ``height`` inches."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Any, path: str | Path) -> Path:
    """Write ``fig`` to ``path`` (its folder created), trimmed to its content; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    return path


def ellipse_points(mean: Any, cov: Any, n_sigma: float = 2.0, n: int = 100) -> np.ndarray:
    """``n`` points (n, 2) on the ``n_sigma`` contour of a 2-D Gaussian (metres)."""
    vals, vecs = np.linalg.eigh(np.asarray(cov, dtype=float))
    vals = np.clip(vals, 0.0, None)
    phi = np.linspace(0.0, 2.0 * np.pi, n)
    circle = np.stack([np.cos(phi), np.sin(phi)])
    return (np.asarray(mean, dtype=float)[:, None] + n_sigma * vecs @ (np.sqrt(vals)[:, None] * circle)).T


def plot_trajectory(path: str | Path, robot_xy: Any, estimates: Mapping[str, tuple[Any, Any]],
                    truth: Any = None, tracks: Mapping[str, Any] | None = None, title: str = "") -> Path:
    """Robot path ``robot_xy`` (N, 2) with its start marked, the true source, and per backend its final
    estimate ``(position (2,), covariance (2, 2))`` with the 2-sigma ellipse; ``tracks`` optionally maps a
    backend to its estimate history (M, 2), drawn thin. Each backend has its own colour, marker and line
    style, and its 2-sigma in the legend. A second panel zooms on the final estimates (and the truth), where
    ellipses of a few centimetres become visible. Writes a PNG and returns its path."""
    return save_figure(trajectory_figure(robot_xy, estimates, truth, tracks, title), path)


def trajectory_figure(robot_xy: Any, estimates: Mapping[str, tuple[Any, Any]], truth: Any = None,
                      tracks: Mapping[str, Any] | None = None, title: str = "") -> Any:
    """The figure of :func:`plot_trajectory` (axes: the overview, then the zoom)."""
    fig = new_figure(12.0, 6.0)
    overview, zoom = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    robot = np.asarray(robot_xy, dtype=float).reshape(-1, 2)
    overview.plot(robot[:, 0], robot[:, 1], color="0.4", lw=1.5, label="robot path")
    overview.plot(robot[0, 0], robot[0, 1], marker="o", color="0.4", ls="none", ms=7, label="robot start")
    overview.annotate("start", robot[0], textcoords="offset points", xytext=(6, -12), fontsize=8, color="0.3")
    for i, (name, (pos, cov)) in enumerate(estimates.items()):
        colour, marker, style = _COLOURS[i % len(_COLOURS)], _MARKERS[i % len(_MARKERS)], _STYLES[i % len(_STYLES)]
        if tracks is not None and name in tracks and len(tracks[name]):
            tr = np.asarray(tracks[name], dtype=float).reshape(-1, 2)
            overview.plot(tr[:, 0], tr[:, 1], color=colour, lw=0.7, alpha=0.5, ls=style)
        pos = np.asarray(pos, dtype=float)
        finite = cov is not None and np.all(np.isfinite(cov))
        two_sigma = 2.0 * float(np.sqrt(max(np.linalg.eigvalsh(np.asarray(cov, dtype=float))[-1], 0.0))) \
            if finite else None
        label = f"{name}" + (f" (2σ {two_sigma:.3g} m)" if two_sigma is not None else "")
        for ax in (overview, zoom):
            ax.plot(pos[0], pos[1], marker=marker, color=colour, ms=8, mew=1.8, ls="none", mfc="none",
                    label=label if ax is overview else None)
            if finite:
                ring = ellipse_points(pos, cov, 2.0)
                ax.plot(ring[:, 0], ring[:, 1], color=colour, lw=1.0, ls=style)
    if truth is not None:
        for ax in (overview, zoom):
            ax.plot(truth[0], truth[1], marker="*", color="black", ms=14, ls="none",
                    label="true source" if ax is overview else None)
    _zoom_on_estimates(zoom, estimates, truth)
    overview.set_aspect("equal", adjustable="datalim")
    zoom.set_aspect("equal", adjustable="box")
    for ax in (overview, zoom):
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(True, alpha=0.3)
    overview.set_title(title or "Robot path, source estimates and 2-sigma ellipses", fontsize=10)
    zoom.set_title("final estimates and 2-sigma ellipses, zoomed", fontsize=10)
    overview.legend(loc="best", fontsize=7)
    return fig


def _zoom_on_estimates(ax: Any, estimates: Mapping[str, tuple[Any, Any]], truth: Any) -> None:
    """Limits of ``ax``: the final estimates and the truth, with a margin (at least 5 cm each way)."""
    points = [np.asarray(p, dtype=float) for p, _ in estimates.values()]
    if truth is not None:
        points.append(np.asarray(truth, dtype=float)[:2])
    if not points:
        return
    pts = np.array(points)
    centre = (pts.max(axis=0) + pts.min(axis=0)) / 2.0
    half = max(float(np.max(pts.max(axis=0) - pts.min(axis=0))) * 0.6, 0.05)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)


def plot_error_vs_time(path: str | Path, series: Mapping[str, tuple[Any, Any]], radius: float | None = 0.5,
                       title: str = "") -> Path:
    """Localisation error (m) against time (s), one line per backend: ``series[name] = (times, errors)``;
    a dotted line at the convergence ``radius``. The error axis is logarithmic (from 1 mm) when the final
    errors span more than two decades, as with time-of-arrival and neural backends side by side. Writes a
    PNG and returns its path."""
    fig = new_figure(7.0, 4.0)
    ax = fig.add_subplot(1, 1, 1)
    for i, (name, (times, errors)) in enumerate(series.items()):
        ax.plot(np.asarray(times, dtype=float), np.asarray(errors, dtype=float), color=_COLOURS[i % len(_COLOURS)],
                ls=_STYLES[i % len(_STYLES)], lw=1.3, label=name)
    if radius is not None:
        ax.axhline(radius, color="0.3", ls=":", lw=1.0, label=f"{radius:g} m")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("localisation error (m)")
    finals = [float(np.asarray(e, dtype=float)[-1]) for _, e in series.values() if len(e)]
    if finals and min(finals) > 0 and max(finals) / min(finals) > 100.0:
        ax.set_yscale("log")
        ax.set_ylim(bottom=1e-3)
    else:
        ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.set_title(title or "Error versus time")
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def plot_boxes(path: str | Path, groups: Mapping[str, Mapping[str, Sequence[float]]], ylabel: str = "final error (m)",
               title: str = "", xlabel: str = "") -> Path:
    """Box plots: ``groups[group][series] = values``; one cluster of boxes per group (e.g. window length)
    and one colour per series (e.g. backend). Fewer than :data:`MIN_BOX_VALUES` values are drawn as points
    instead of a box, and the title then says how few there are. Writes a PNG and returns its path."""
    return save_figure(boxes_figure(groups, ylabel, title, xlabel), path)


def boxes_figure(groups: Mapping[str, Mapping[str, Sequence[float]]], ylabel: str = "final error (m)",
                 title: str = "", xlabel: str = "") -> Any:
    """The figure of :func:`plot_boxes`."""
    fig = new_figure(max(6.0, 1.6 * len(groups) + 2.0), 4.2)
    ax = fig.add_subplot(1, 1, 1)
    series_names: list[str] = []
    for g in groups.values():
        series_names += [s for s in g if s not in series_names]
    width = 0.8 / max(len(series_names), 1)
    fewest = np.inf
    for j, s in enumerate(series_names):
        data, positions = [], []
        for i, g in enumerate(groups.values()):
            values = [v for v in g.get(s, []) if np.isfinite(v)]
            if values:
                data.append(values)
                positions.append(i + (j - (len(series_names) - 1) / 2) * width)
        if not data:
            continue
        colour = _COLOURS[j % len(_COLOURS)]
        boxed = [k for k, values in enumerate(data) if len(values) >= MIN_BOX_VALUES]
        if boxed:
            ax.boxplot([data[k] for k in boxed], positions=[positions[k] for k in boxed], widths=width * 0.9,
                       patch_artist=True, manage_ticks=False, boxprops={"facecolor": colour, "alpha": 0.6},
                       medianprops={"color": "black"}, flierprops={"markersize": 3})
        for k, values in enumerate(data):
            if len(values) < MIN_BOX_VALUES:  # too few for a box: the values themselves
                ax.plot(np.full(len(values), positions[k]), values, marker=_MARKERS[j % len(_MARKERS)],
                        color=colour, ls="none", ms=6)
        ax.plot([], [], color=colour, lw=6, alpha=0.6, label=s)
        fewest = min(fewest, min(len(values) for values in data))
    ax.set_xticks(range(len(groups)))
    ax.set_xticklabels(list(groups))
    ax.set_ylabel(ylabel)
    if xlabel:
        ax.set_xlabel(xlabel)
    ax.set_ylim(bottom=0.0)
    ax.grid(True, axis="y", alpha=0.3)
    if fewest < MIN_BOX_VALUES:
        note = f"points, not boxes: {int(fewest)} run{'s' if fewest != 1 else ''} per box at the fewest"
        title = f"{title}\n({note})" if title else note
    ax.set_title(title, fontsize=10)
    ax.legend(loc="best", fontsize=8)
    return fig
