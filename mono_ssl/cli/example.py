"""``mono-ssl example``: a short range-only localisation example with no audio.

The paper's real-robot setting (Section IV): the robot drives a 1 m-radius counter-clockwise circle from
the origin heading +x, with the microphone 0.1 m ahead of its centre; a static source sits at (2, 2.5) m.
Ranges are the true sensor-source distances plus Gaussian noise; every chosen backend fuses the same
measurements and the command prints a table of final error, mean error and cost per update.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

DEFAULT_BACKENDS = ("ekf", "ukf", "isam2", "batch")
SOURCE = (2.0, 2.5)  # the paper's Location A, m
SENSOR_OFFSET = (0.1, 0.0)  # microphone in the robot frame, m


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--backend", action="append", metavar="NAME", dest="backends",
                        help="backend to run: a registered type or a backend YAML (repeatable; "
                             f"default: {', '.join(DEFAULT_BACKENDS)})")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the range noise (default 0)")
    parser.add_argument("--sigma", type=float, default=0.1, help="range noise standard deviation, m (default 0.1)")
    parser.add_argument("--measurements", type=int, default=300,
                        help="number of ranges spread evenly over one lap (default 300)")


@dataclass(frozen=True)
class ExampleRow:
    """One backend's result: ``final_error`` (m) of the last estimate from the true source, ``mean_error`` (m)
    the mean over every update's estimate, ``update_us`` the mean wall time of one ``update`` (µs), and the
    final ``position`` (m)."""

    backend: str
    final_error: float
    mean_error: float
    update_us: float
    position: tuple[float, float]


def backend_config(name: str):
    """The backend config for ``name``: a YAML file, a shipped ``configs/backends/<name>.yaml``, or its type."""
    from mono_ssl.errors import UserError
    from mono_ssl.paths import resolve_backend_config
    from mono_ssl.registry import names

    resolved = resolve_backend_config(name)
    if resolved is None:
        raise UserError(f"--backend {name!r} is neither a YAML file nor a backend type; "
                        f"types: {', '.join(names('backend'))}")
    return resolved


def simulate_ranges(seed: int = 0, sigma: float = 0.1, count: int = 300):
    """Noisy :class:`RangeMeasurement`s from one lap of the paper's circle to the source at ``SOURCE``."""
    import numpy as np

    from mono_ssl.errors import UserError
    from mono_ssl.geometry import sensor_positions
    from mono_ssl.trajectories import circle
    from mono_ssl.types import RangeMeasurement

    if not (np.isfinite(sigma) and sigma > 0):
        raise UserError(f"--sigma must be a finite number > 0 m, got {sigma!r}")
    if count < 3:
        raise UserError(f"--measurements must be at least 3, got {count}")
    trajectory = circle(radius=1.0)
    idx = np.linspace(0, len(trajectory) - 1, count).round().astype(int)
    poses = trajectory.poses[idx]
    truth = np.hypot(*(sensor_positions(poses, SENSOR_OFFSET) - np.asarray(SOURCE)).T)
    noisy = np.abs(truth + np.random.default_rng(seed).normal(0.0, sigma, count))  # a range is never negative
    return [RangeMeasurement(float(t), tuple(p), float(r), sigma, sensor_offset=SENSOR_OFFSET)
            for t, p, r in zip(trajectory.times[idx], poses, noisy, strict=True)]


def run_example(backends: tuple[str, ...] | list[str] = DEFAULT_BACKENDS, seed: int = 0, sigma: float = 0.1,
                count: int = 300) -> list[ExampleRow]:
    """Fuse the same simulated ranges with each backend; one :class:`ExampleRow` per backend."""
    import time

    import numpy as np

    from mono_ssl.registry import build_backend

    measurements = simulate_ranges(seed, sigma, count)
    configs = [backend_config(name) for name in backends]  # fail on a bad name before any work
    rows = []
    for name, config in zip(backends, configs, strict=True):
        backend = build_backend(config)
        errors, cost = [], 0.0
        for m in measurements:
            start = time.perf_counter()
            est = backend.update(m)
            cost += time.perf_counter() - start
            errors.append(est.error_to(SOURCE))
        final = backend.estimate(0)
        rows.append(ExampleRow(name, final.error_to(SOURCE), float(np.mean(errors)), 1e6 * cost / len(measurements),
                               (float(final.position[0]), float(final.position[1]))))
    return rows


def format_table(rows: list[ExampleRow]) -> str:
    """The rows as a fixed-width text table."""
    lines = [f"{'backend':<16} {'x (m)':>8} {'y (m)':>8} {'final err (m)':>14} {'mean err (m)':>13} "
             f"{'us/update':>10}"]
    for r in rows:
        lines.append(f"{r.backend:<16} {r.position[0]:8.3f} {r.position[1]:8.3f} {r.final_error:14.4f} "
                     f"{r.mean_error:13.4f} {r.update_us:10.1f}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    backends = tuple(args.backends or DEFAULT_BACKENDS)
    rows = run_example(backends, seed=args.seed, sigma=args.sigma, count=args.measurements)
    print(f"range-only example: 1 m circle, source at {SOURCE} m, sensor offset {SENSOR_OFFSET} m, "
          f"{args.measurements} ranges with sigma {args.sigma} m, seed {args.seed}")
    print(format_table(rows))
    return 0
