"""``mono-ssl compare``: a Monte-Carlo comparison of backends and window lengths in simulation.

Writes ``runs.csv``, ``summary.md`` and ``boxes.png``. The comparison itself is :mod:`mono_ssl.comparison`;
this module parses the arguments, calls it and prints.
"""

from __future__ import annotations

import argparse

DEFAULT_CONFIG = "compare"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=DEFAULT_CONFIG, metavar="FILE",
                        help="comparison config: a YAML file or a shipped config name (default: compare)")
    parser.add_argument("--out", default="out/compare", metavar="DIR", help="output directory (default: out/compare)")
    parser.add_argument("--workers", type=int, default=1, metavar="N", help="worker processes (default 1)")
    parser.add_argument("--limit", type=int, default=None, metavar="N",
                        help="run only the first N (room, source, trajectory, seed) units (a quick look)")


def run(args: argparse.Namespace) -> int:
    import time

    from mono_ssl import comparison
    from mono_ssl.config import load_config
    from mono_ssl.errors import UserError
    from mono_ssl.paths import find_config, prepare_output_dir
    from mono_ssl.registry import build_backend

    if args.workers < 1:
        raise UserError(f"--workers must be >= 1, got {args.workers}")
    if args.limit is not None and args.limit < 1:
        raise UserError(f"--limit must be >= 1, got {args.limit}")
    out_dir = prepare_output_dir(args.out)
    path = find_config(args.config)
    plan = comparison.parse_plan(load_config(path), str(path))
    for cfg in plan["backends"].values():  # fail on a bad backend config now, not in a worker
        build_backend(cfg)
    todo = comparison.units(plan)[: args.limit] if args.limit else comparison.units(plan)
    print(f"{len(todo)} recordings x {len(plan['windows'])} windows x {len(plan['backends'])} backends = "
          f"{len(todo) * len(plan['windows']) * len(plan['backends'])} runs on {args.workers} worker(s)", flush=True)
    tic = time.perf_counter()
    rows = comparison.run_units(plan, todo, args.workers)
    elapsed = time.perf_counter() - tic
    table = comparison.write_outputs(out_dir, path, plan, rows, len(todo), elapsed, args.workers)
    print(table)
    print(f"{elapsed:.1f} s; wrote {out_dir / 'runs.csv'}, summary.md, boxes.png")
    return 0
