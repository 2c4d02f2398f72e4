"""Per-update cost of each range-only backend as the number of measurements of one landmark grows.

Feeds noisy ranges (sigma 0.1 m) from the paper's circle (1 m radius, 0.04 m/s, 10 Hz, as many laps as
needed) to a source at (2, 2.5) through ``Backend.update`` one at a time and prints, for each backend,
the mean wall-clock cost of one update around 100, 1,000 and 10,000 measurements (over the last 10 %
of the updates before each mark), the ratios, and the final error. ``batch`` re-solves all n measurements
on every update (O(n) each, O(n²) in total), so it is capped (``--batch-cap``) and reported n/a past it.

``--sigma-model neural`` gives each range the neural front-end's sigma, ``max(0.02, 0.148 + 0.225 * range)``
(m), instead of 0.1 m; ``--constant-range 0.3`` replaces every range by 0.3 m, what the shipped neural
front-end returns on ``benchmarks/pipeline.py``'s chirp audio (biased ranges: large residuals). Together
they replay the neural pipeline run for ``batch`` without the front-end::

    python benchmarks/backends.py --backends batch --sizes 157 1570 --batch-cap 1570 \
        --sigma-model neural --constant-range 0.3

``--scale``, ``--bias`` (m) and ``--noise`` (m) make each range ``scale * true + bias + N(0, noise²)``
(default 1, 0 and 0.1 m). With the neural sigma model, ``--scale 0.73 --bias 0.3 --noise 0.3`` mimics the
shipped neural front-end on the demo's simulated recording (biased, noisy ranges with sigmas of 0.2-0.8 m)::

    python benchmarks/backends.py --backends isam2 batch --sizes 157 1570 --batch-cap 1570 \
        --sigma-model neural --scale 0.73 --bias 0.3 --noise 0.3

Each row's note gives the mean cost over all updates; with ``batch`` run on the same measurements it also
gives each backend's final distance from ``batch``'s estimate (the full nonlinear reference).

Run: ``python benchmarks/backends.py`` (about a minute on a laptop core).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import yaml

from mono_ssl import build_backend, load_config
from mono_ssl.geometry import sensor_positions
from mono_ssl.trajectories import circle
from mono_ssl.types import Estimate, RangeMeasurement

if TYPE_CHECKING:  # run as a file, ``backends`` is this script until main() unshadows the package
    from backends.base import Backend

SOURCE = (2.0, 2.5)
OFFSET = (0.1, 0.0)
CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs" / "backends"
GOALS = {"ekf": "<= 20 us", "ukf": "<= 100 us", "isam2": "<= 1 ms, 10k/1k <= 1.5", "batch": "(reference)"}


SIGMA_MODELS = ("constant", "neural")


def neural_sigma(ranges: np.ndarray) -> np.ndarray:
    """The neural front-end's sigma (m) of each range (m)."""
    return np.maximum(0.02, 0.148 + 0.225 * np.asarray(ranges, dtype=float))


def measurements(n: int, sigma: float = 0.1, seed: int = 0, sigma_model: str = "constant",
                 constant_range: float | None = None, scale: float = 1.0, bias: float = 0.0,
                 noise: float | None = None) -> list[RangeMeasurement]:
    """``n`` noisy ranges at 10 Hz along the paper's circle, repeated lap after lap.

    Each range is ``scale * true + bias + N(0, noise²)`` (m; ``noise`` None: ``sigma``), clipped at 0.
    ``sigma_model`` ``constant``: every sigma is ``sigma`` (m); ``neural``: :func:`neural_sigma` of the
    range. ``constant_range`` (m): every range is this instead (the noise is then not added).
    """
    lap_seconds = 2 * math.pi * 1.0 / 0.04
    traj = circle(laps=math.ceil(n / (10.0 * lap_seconds)) + 0.01)
    poses, times = traj.poses[:n], traj.times[:n]
    true = np.linalg.norm(sensor_positions(poses, OFFSET) - np.asarray(SOURCE), axis=1)
    noise = sigma if noise is None else noise
    ranges = np.maximum(scale * true + bias + noise * np.random.default_rng(seed).standard_normal(n), 0.0)
    if constant_range is not None:
        ranges = np.full(n, float(constant_range))
    sigmas = neural_sigma(ranges) if sigma_model == "neural" else np.full(n, float(sigma))
    return [RangeMeasurement(float(t), tuple(p), float(r), float(sg), OFFSET)
            for t, p, r, sg in zip(times, poses, ranges, sigmas)]


def backend_config(name: str) -> tuple[dict, str]:
    """The shipped config of ``name`` when there is one, else its defaults; and a label saying which."""
    path = CONFIG_DIR / f"{name}.yaml"
    if path.is_file():
        return load_config(path), str(path.relative_to(CONFIG_DIR.parents[1]))
    return {"type": name}, "defaults"


def time_updates(name: str, data: list[RangeMeasurement],
                 overrides: dict | None = None) -> tuple[np.ndarray, Estimate, Backend]:
    """Seconds taken by each ``update`` call, the final estimate and the backend (for its counters).

    ``overrides``: keys replacing those of the backend's config.
    """
    config, _ = backend_config(name)
    backend = build_backend({**config, **(overrides or {})})
    costs = np.empty(len(data))
    clock = time.perf_counter
    estimate = None
    for i, m in enumerate(data):
        start = clock()
        estimate = backend.update(m)
        costs[i] = clock() - start
    return costs, estimate, backend


def parse_overrides(items: list[str], names: list[str]) -> dict[str, dict]:
    """``NAME.KEY=VALUE`` (VALUE in YAML) per backend name; a bad item raises ValueError naming it."""
    out: dict[str, dict] = {name: {} for name in names}
    for item in items:
        target, sep, value = item.partition("=")
        name, dot, key = target.partition(".")
        if not sep or not dot or not key:
            raise ValueError(f"--set {item!r}: expected NAME.KEY=VALUE, e.g. isam2.summarize_every=0")
        if name not in out:
            raise ValueError(f"--set {item!r}: {name!r} is not one of --backends ({', '.join(names)})")
        try:
            out[name][key] = float(value)  # YAML 1.1 reads 5e-4 as a string
        except ValueError:
            out[name][key] = yaml.safe_load(value)
    return out


def window_cost(costs: np.ndarray, n: int) -> tuple[float, float]:
    """Median and mean cost (s) of the updates in ``[0.9 n, n)``: the cost *at* n measurements.

    The median resists other processes pre-empting this one; the mean includes a solver's periodic
    expensive steps (relinearisation), so both are shown.
    """
    window = costs[int(0.9 * n):n]
    return float(np.median(window)), float(np.mean(window))


def _seconds(seconds: float) -> str:
    return f"{seconds * 1e6:.1f} us" if seconds < 1e-3 else f"{seconds * 1e3:.2f} ms"


def _count(n: int) -> str:
    return f"{n // 1000}k" if n >= 1000 and n % 1000 == 0 else str(n)


def format_cost(cost: tuple[float, float] | None) -> str:
    if cost is None:
        return "n/a"
    return f"{_seconds(cost[0])} ({_seconds(cost[1])})"


def version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "?"


def _unshadow_backends_package() -> None:
    """This script shares its name with the ``backends`` package; run as a file, its folder is first on
    ``sys.path`` and the registry's ``import backends.ekf`` would find this script. Drop that folder."""
    here = Path(__file__).resolve().parent
    sys.path[:] = [p for p in sys.path if Path(p or os.getcwd()).resolve() != here]


def main(argv: list[str] | None = None) -> int:
    _unshadow_backends_package()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backends", nargs="+", default=["ekf", "ukf", "isam2", "batch"])
    parser.add_argument("--sizes", nargs="+", type=int, default=[100, 1000, 10000])
    parser.add_argument("--batch-cap", type=int, default=1000, help="largest n fed to batch (default 1000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sigma-model", choices=SIGMA_MODELS, default="constant",
                        help="constant: sigma 0.1 m; neural: max(0.02, 0.148 + 0.225 * range) m")
    parser.add_argument("--constant-range", type=float, default=None,
                        help="replace every range by this, m (0.3: the neural front-end on chirp audio)")
    parser.add_argument("--scale", type=float, default=1.0, help="range = scale * true + bias + noise (default 1)")
    parser.add_argument("--bias", type=float, default=0.0, help="range bias, m (default 0)")
    parser.add_argument("--noise", type=float, default=0.1, help="std of the range noise, m (default 0.1)")
    parser.add_argument("--set", action="append", default=[], metavar="NAME.KEY=VALUE",
                        help="override one key of a backend's config (VALUE in YAML); repeatable")
    args = parser.parse_args(argv)
    try:
        overrides = parse_overrides(args.set, args.backends)
    except (ValueError, yaml.YAMLError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    sizes = sorted(args.sizes)
    data = measurements(sizes[-1], seed=args.seed, sigma_model=args.sigma_model, constant_range=args.constant_range,
                        scale=args.scale, bias=args.bias, noise=args.noise)
    sigma_text = "sigma 0.1 m" if args.sigma_model == "constant" else "sigma max(0.02, 0.148 + 0.225 r) m"
    range_text = (f", every range {args.constant_range} m" if args.constant_range is not None else
                  f", range {args.scale:g} * true + {args.bias:g} + N(0, {args.noise:g}^2) m")

    print(f"# backend per-update cost: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"{platform.system()} {platform.release()}, load average {os.getloadavg()[0]:.1f} at start")
    print(f"# python {platform.python_version()}, numpy {np.__version__}, filterpy {version('filterpy')}, "
          f"gtsam {version('gtsam')}; one landmark, circle trajectory, {sigma_text}{range_text}, seed {args.seed}")
    print("# cost at n = median (mean) wall time of one update() over updates [0.9 n, n); ratios of the medians")
    tail_ratio = len(sizes) > 2  # with two sizes the second ratio would repeat the first
    head = (["backend", "config"] + [f"n={n:,}" for n in sizes] + [f"{_count(sizes[-1])}/{_count(sizes[0])}"]
            + ([f"{_count(sizes[-1])}/{_count(sizes[-2])}"] if tail_ratio else []) + ["final err", "goal"])
    rows = [head]
    notes = []
    finals: dict[str, tuple[int, Estimate]] = {}
    for name in args.backends:
        label = backend_config(name)[1]
        if overrides[name]:
            label += " + " + ", ".join(f"{k}={v}" for k, v in overrides[name].items())
        cap = min(args.batch_cap, sizes[-1]) if name == "batch" else sizes[-1]
        try:
            costs, estimate, backend = time_updates(name, data[:cap], overrides[name])
            error = estimate.error_to(SOURCE)
        except Exception as exc:  # a benchmark reports a broken backend and goes on with the others
            rows.append([name, label] + ["error"] * (len(sizes) + 2 + tail_ratio) + [GOALS.get(name, "")])
            notes.append(f"{name}: {type(exc).__name__}: {exc}")
            continue
        at = [window_cost(costs, n) if n <= cap else None for n in sizes]
        ratio_all = f"{at[-1][0] / at[0][0]:.2f}" if at[-1] is not None else "n/a"
        ratio_tail = f"{at[-1][0] / at[-2][0]:.2f}" if at[-1] is not None and at[-2] is not None else "n/a"
        rows.append([name, label] + [format_cost(c) for c in at] + [ratio_all] + ([ratio_tail] if tail_ratio else [])
                    + [f"{error:.4f} m", GOALS.get(name, "")])
        finals[name] = (cap, estimate)
        summaries = f", {backend.summaries} summaries" if hasattr(backend, "summaries") else ""
        notes.append(f"{name}: mean over all {len(costs):,} updates {_seconds(float(np.mean(costs)))}{summaries}")
        if cap < sizes[-1]:
            notes.append(f"{name}: n/a past n={cap:,}: it re-solves all n measurements on every update "
                         f"(O(n) per update, O(n^2) in total); raise --batch-cap to measure it")
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    for r in rows:
        print("  ".join(cell.ljust(w) for cell, w in zip(r, widths)).rstrip())
    for note in notes:
        print(f"# {note}")
    reference = finals.get("batch")
    for name, (n, estimate) in finals.items():
        if reference is not None and name != "batch" and n == reference[0]:
            ref = reference[1]
            cov = np.max(np.abs(estimate.covariance - ref.covariance)) / np.max(np.abs(ref.covariance))
            print(f"# {name} vs batch after {n:,} updates: position {np.hypot(*(estimate.position - ref.position)):.2e}"
                  f" m apart, covariance max |diff| / max |batch| {cov:.2%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
