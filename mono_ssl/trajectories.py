"""Robot trajectories: timestamped planar poses (s; m; rad).

The paper's real experiment drives a 1 m-radius circle starting at the origin heading +x,
counter-clockwise, at about 0.04 m/s; the global frame is the robot's start pose.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import MeasurementError
from .geometry import wrap_angle


@dataclass(frozen=True)
class Trajectory:
    """Poses ``(N, 3)`` stamped with strictly increasing ``times`` ``(N,)``."""

    times: np.ndarray
    poses: np.ndarray

    def __post_init__(self) -> None:
        times = np.array(self.times, dtype=float)
        poses = np.array(self.poses, dtype=float)
        if times.ndim != 1 or len(times) == 0:
            raise MeasurementError(f"trajectory times must be a non-empty 1-D array, got shape {times.shape}")
        if poses.shape != (len(times), 3):
            raise MeasurementError(f"trajectory poses must have shape ({len(times)}, 3), got {poses.shape}")
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(poses))):
            raise MeasurementError("trajectory times and poses must be finite")
        if np.any(np.diff(times) <= 0):
            k = int(np.argmax(np.diff(times) <= 0))
            raise MeasurementError(f"trajectory times must increase strictly; times[{k + 1}]={times[k + 1]!r} "
                                   f"after times[{k}]={times[k]!r}")
        times.setflags(write=False)
        poses.setflags(write=False)
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "poses", poses)

    def __len__(self) -> int:
        return len(self.times)

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])

    def at(self, t: np.ndarray | float) -> np.ndarray:
        """Poses interpolated at time(s) ``t``."""
        from .geometry import interpolate_poses

        return interpolate_poses(self.times, self.poses, t)


def circle(radius: float = 1.0, speed: float = 0.04, rate: float = 10.0, laps: float = 1.0,
           start: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Trajectory:
    """Counter-clockwise circle through ``start`` tangent to its heading (the paper's trajectory)."""
    if radius <= 0 or speed <= 0 or rate <= 0 or laps <= 0:
        raise MeasurementError(f"circle needs radius, speed, rate, laps > 0; got {radius}, {speed}, {rate}, {laps}")
    duration = laps * 2 * np.pi * radius / speed
    t = np.arange(0.0, duration + 0.5 / rate, 1.0 / rate)
    phi = speed * t / radius
    x0, y0, th0 = start
    # robot frame: centre at (0, radius); point at angle phi along the circle
    lx, ly = radius * np.sin(phi), radius * (1 - np.cos(phi))
    c, s = np.cos(th0), np.sin(th0)
    poses = np.column_stack([x0 + c * lx - s * ly, y0 + s * lx + c * ly, wrap_angle(th0 + phi)])
    return Trajectory(t, poses)


def lawnmower(width: float = 4.0, height: float = 4.0, lanes: int = 5, speed: float = 0.5, rate: float = 10.0,
              start: tuple[float, float] = (0.0, 0.0)) -> Trajectory:
    """Back-and-forth sweep of ``lanes`` lanes along x, spaced evenly over ``height`` in y."""
    if lanes < 2:
        raise MeasurementError(f"lawnmower needs at least 2 lanes, got {lanes}")
    ys = np.linspace(0.0, height, lanes)
    corners = []
    for i, y in enumerate(ys):
        xs = (0.0, width) if i % 2 == 0 else (width, 0.0)
        corners += [(xs[0], y), (xs[1], y)]
    return through_waypoints(np.asarray(corners) + np.asarray(start), speed=speed, rate=rate)


def through_waypoints(waypoints: np.ndarray, speed: float = 0.3, rate: float = 10.0) -> Trajectory:
    """Constant-speed straight segments through ``waypoints`` (M, 2); heading along travel."""
    wp = np.asarray(waypoints, dtype=float)
    if wp.ndim != 2 or wp.shape[1] != 2 or len(wp) < 2:
        raise MeasurementError(f"waypoints must have shape (M>=2, 2), got {wp.shape}")
    seg = np.diff(wp, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    keep = lengths > 1e-9
    wp = np.vstack([wp[:1], wp[1:][keep]])
    seg, lengths = seg[keep], lengths[keep]
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    t = np.arange(0.0, cum[-1] / speed + 0.5 / rate, 1.0 / rate)
    s = np.minimum(t * speed, cum[-1])
    idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    frac = (s - cum[idx]) / lengths[idx]
    xy = wp[idx] + frac[:, None] * seg[idx]
    heading = np.arctan2(seg[idx, 1], seg[idx, 0])
    return Trajectory(t, np.column_stack([xy, heading]))


def random_waypoints(n: int = 6, bounds: tuple[float, float, float, float] = (-2.0, 2.0, -2.0, 2.0),
                     speed: float = 0.3, rate: float = 10.0, seed: int | None = None) -> Trajectory:
    """Straight segments through ``n`` waypoints drawn uniformly in ``(xmin, xmax, ymin, ymax)``."""
    rng = np.random.default_rng(seed)
    xmin, xmax, ymin, ymax = bounds
    wp = np.column_stack([rng.uniform(xmin, xmax, n), rng.uniform(ymin, ymax, n)])
    return through_waypoints(wp, speed=speed, rate=rate)


# --------------------------------------------------------------------------- from a config
TRAJECTORY_TYPES = ("circle", "lawnmower", "waypoints", "random")


def trajectory_params(kind: str) -> dict[str, Any]:
    """The config parameters of a trajectory of type ``kind`` (one of :data:`TRAJECTORY_TYPES`)."""
    from .config import Param, positive

    rate = Param(10.0, "float", "pose rate, Hz", check=positive, check_doc="> 0")
    speed = Param(0.04 if kind == "circle" else 0.3, "float", "speed, m/s", check=positive, check_doc="> 0")
    if kind == "circle":
        return {"radius": Param(1.0, "float", "radius, m", check=positive, check_doc="> 0"), "speed": speed,
                "laps": Param(1.0, "float", "number of laps", check=positive, check_doc="> 0"), "rate": rate,
                "start": Param((0.0, 0.0, 0.0), "vector", "start pose (x, y, theta)", length=3)}
    if kind == "lawnmower":
        return {"width": Param(2.0, "float", "lane length, m", check=positive, check_doc="> 0"),
                "height": Param(2.0, "float", "span across lanes, m", check=positive, check_doc="> 0"),
                "lanes": Param(3, "int", "number of lanes", check=lambda n: n >= 2, check_doc=">= 2"),
                "speed": speed, "rate": rate, "start": Param((0.0, 0.0), "vector", "start (x, y), m", length=2)}
    if kind == "waypoints":
        return {"points": Param(kind="any", doc="list of (x, y) waypoints, m"), "speed": speed, "rate": rate}
    return {"n": Param(6, "int", "number of waypoints", check=lambda n: n >= 2, check_doc=">= 2"),
            "bounds": Param((-1.0, 1.0, 0.0, 2.0), "vector", "(xmin, xmax, ymin, ymax), m", length=4),
            "speed": speed, "rate": rate, "seed": Param(0, "int", "waypoint seed")}


def build_trajectory(config: Mapping[str, Any], owner: str = "the trajectory") -> Trajectory:
    """A :class:`~mono_ssl.trajectories.Trajectory` from ``{type: circle | lawnmower | waypoints | random, ...}``."""
    from .config import parse_params, where
    from .errors import ConfigError

    if not isinstance(config, Mapping):
        raise ConfigError(f"{where(config)}: {owner} must be a mapping with a 'type' key, got {config!r}")
    kind = config.get("type")
    if kind not in TRAJECTORY_TYPES:
        raise ConfigError(f"{where(config, 'type')}: key 'type' of {owner} must be one of "
                          f"{', '.join(TRAJECTORY_TYPES)}; got {kind!r}")
    p = parse_params(trajectory_params(kind), config, owner=f"{owner} ({kind})")
    try:
        if kind == "circle":
            return circle(p["radius"], p["speed"], p["rate"], p["laps"], p["start"])
        if kind == "lawnmower":
            return lawnmower(p["width"], p["height"], p["lanes"], p["speed"], p["rate"], p["start"])
        if kind == "waypoints":
            try:
                points = np.asarray(p["points"], dtype=float)
            except (TypeError, ValueError):
                raise ConfigError(f"{where(config, 'points')}: key 'points' of {owner} must be a list of "
                                  f"[x, y] pairs, got {p['points']!r}") from None
            return through_waypoints(points, p["speed"], p["rate"])
        return random_waypoints(p["n"], p["bounds"], p["speed"], p["rate"], p["seed"])
    except MeasurementError as exc:
        raise ConfigError(f"{where(config)}: {owner}: {exc}") from None
