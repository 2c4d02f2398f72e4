"""Monte-Carlo comparisons of backends and window lengths in simulation (what ``mono-ssl compare`` runs).

Every combination of room, source location, trajectory and seed of a comparison config is simulated once;
the front-ends then run over that recording once per window length, and every backend fuses the same
measurements. :func:`parse_plan` checks a config into a plan of plain, picklable values, :func:`run_units`
runs its units (in worker processes: spawn start method, safe on every platform), and :func:`write_outputs`
writes ``runs.csv`` (one row per run, backend and window), ``summary.md`` (backend x window: mean and median
final error, mean time-averaged error, median convergence time, final NEES) and ``boxes.png``. The paper's
experiments (Section V, Table IV): Locations A-D and windows 0.2 / 0.4 / 0.6 / 0.8 s.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

COMPARE_KEYS = ("rooms", "frame_origin", "sources", "source_height", "microphone", "trajectories", "seeds",
                "windows", "audio", "pipeline", "frontend", "frontends", "backends", "scoring", "seed")
CSV_COLUMNS = ("room", "rt60_s", "source", "source_x", "source_y", "trajectory", "seed", "window_s", "backend",
               "final_error_m", "mean_error_m", "median_error_m", "convergence_time_s", "final_x", "final_y",
               "final_sigma_m", "final_nees", "update_cost_us", "updates", "failures", "segments", "rejected",
               "frontend_ms_per_segment")



def parse_plan(config: Mapping[str, Any], owner: str) -> dict[str, Any]:
    """Check a comparison config and return a plan of plain, picklable values."""
    from .config import Param, parse_params, section, where
    from .errors import ConfigError
    from .scene import (
        backend_configs,
        check_keys,
        frontend_configs,
        int_key,
        parse_section,
        section_params,
        split_routes,
        vector_key,
    )
    from .trajectories import build_trajectory

    check_keys(config, COMPARE_KEYS, owner)
    rooms_value = config.get("rooms")
    if not isinstance(rooms_value, list) or not rooms_value:
        raise ConfigError(f"{where(config, 'rooms')}: key 'rooms' of {owner} must be a non-empty list of "
                          f"{{dim: [Lx, Ly, Lz], rt60: T}} mappings, got {rooms_value!r}")
    frame_origin = vector_key(config, "frame_origin", 3, (0.0, 0.0, 0.0), owner)
    rooms = []
    for i, r in enumerate(rooms_value):
        p = parse_params(section_params()["room"], r, owner=f"rooms[{i}]", ignore=())
        rooms.append({"name": f"room{i}", **p, "frame_origin": p["frame_origin"] or frame_origin})
    sources_sec = section(config, "sources", owner)
    assert sources_sec is not None
    if not sources_sec:
        raise ConfigError(f"{where(config, 'sources')}: section 'sources' of {owner} names no source")
    sources = {}
    for label, pos in sources_sec.items():
        sources[str(label)] = parse_params({"position": Param(kind="vector", length=2)}, {"position": pos},
                                           owner=f"sources.{label} at {where(sources_sec, label)}")["position"]
    source_height = parse_params({"source_height": Param(1.2, "float", check=lambda h: h > 0, check_doc="> 0")},
                                 {k: config[k] for k in ("source_height",) if k in config}, owner)["source_height"]
    traj_sec = section(config, "trajectories", owner)
    assert traj_sec is not None
    if not traj_sec:
        raise ConfigError(f"{where(config, 'trajectories')}: section 'trajectories' of {owner} names none")
    trajectories = {str(k): build_trajectory(v, owner=f"trajectory {k!r}") for k, v in traj_sec.items()}
    seeds = _int_list(config, "seeds", owner)
    windows = _float_list(config, "windows", owner)
    pipe = parse_section(config, "pipeline", owner, required=False)
    if "window" in (section(config, "pipeline", owner, required=False) or {}):
        raise ConfigError(f"{where(config['pipeline'], 'window')}: the comparison takes its windows from "
                          f"'windows:', not pipeline.window")
    return {
        "rooms": rooms, "sources": sources, "source_height": source_height,
        "microphone": parse_section(config, "microphone", owner, required=False),
        "trajectories": {k: (t.times.copy(), t.poses.copy()) for k, t in trajectories.items()},
        "seeds": seeds, "windows": windows,
        "audio": parse_section(config, "audio", owner, required=False), "pipeline": pipe,
        **_frontends_and_backends(config, owner, frontend_configs, backend_configs, split_routes),
        "scoring": parse_section(config, "scoring", owner, required=False),
        "base_seed": int_key(config, "seed", 0, owner) if "seed" in config else 0,
    }


def _frontends_and_backends(config: Mapping[str, Any], owner: str, frontend_configs: Any, backend_configs: Any,
                            split_routes: Any) -> dict[str, Any]:
    from .scene import EVERY_KEY, frontend_every

    frontends = frontend_configs(config, owner)
    backends, routes = split_routes(backend_configs(config, owner), list(frontends))
    every = frontend_every(frontends)
    frontends = {label: {k: v for k, v in cfg.items() if k != EVERY_KEY} for label, cfg in frontends.items()}
    return {"frontends": frontends, "frontend": next(iter(frontends.values())),
            "backends": {k: dict(v) for k, v in backends.items()}, "routes": routes, "every": every}


def _list(config: Mapping[str, Any], key: str, owner: str) -> list[Any]:
    from .config import where
    from .errors import ConfigError

    value = config.get(key)
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where(config, key)}: key {key!r} of {owner} must be a non-empty list, got {value!r}")
    return value


def _int_list(config: Mapping[str, Any], key: str, owner: str) -> list[int]:
    from .config import where
    from .errors import ConfigError

    values = _list(config, key, owner)
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        raise ConfigError(f"{where(config, key)}: key {key!r} of {owner} must be a list of integers, got {values!r}")
    return [int(v) for v in values]


def _float_list(config: Mapping[str, Any], key: str, owner: str) -> list[float]:
    from .config import where
    from .errors import ConfigError

    values = _list(config, key, owner)
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in values):
        raise ConfigError(f"{where(config, key)}: key {key!r} of {owner} must be a list of numbers > 0, "
                          f"got {values!r}")
    return [float(v) for v in values]


def units(plan: Mapping[str, Any]) -> list[tuple[int, str, str, int]]:
    """Every (room index, source label, trajectory label, seed) work unit, in a fixed order."""
    return [(r, s, t, seed) for r in range(len(plan["rooms"])) for s in plan["sources"]
            for t in plan["trajectories"] for seed in plan["seeds"]]


_FRONTEND_CACHE: dict[str, Any] = {}


#: Front-ends with state from segment to segment (or per-run settings): rebuilt for every run.
_STATEFUL_FRONTENDS = ("oracle", "toa")


def _frontend(cfg: Mapping[str, Any]) -> Any:
    # A learned front-end is loaded once per worker process; the others are rebuilt per run.
    from .registry import build_frontend

    if cfg.get("type") in _STATEFUL_FRONTENDS:
        return build_frontend(cfg)
    key = repr(sorted(cfg.items()))
    if key not in _FRONTEND_CACHE:
        _FRONTEND_CACHE[key] = build_frontend(cfg)
        if "torch" in sys.modules:
            # Per-segment work is too small to share between threads (see scene.limit_threads), and
            # workers already occupy the cores.
            sys.modules["torch"].set_num_threads(1)
    return _FRONTEND_CACHE[key]


def run_unit(plan: Mapping[str, Any], unit: tuple[int, str, str, int]) -> list[dict[str, Any]]:
    """Simulate one unit and score every (window, backend) on it: one CSV row each. Runs in a worker."""
    import numpy as np

    from .pipeline import localize_recording
    from .scene import build_backends, score_traces, simulate
    from .trajectories import Trajectory

    r, s, t, seed = unit
    room = plan["rooms"][r]
    truth = plan["sources"][s]
    times, poses = plan["trajectories"][t]
    trajectory = Trajectory(times, poses)
    source = {"position": truth, "height": plan["source_height"]}
    run_seed = int(plan["base_seed"]) * 1_000_003 + seed * 7919 + r * 104_729 + sorted(plan["sources"]).index(s)
    recording = simulate(room, room["frame_origin"], source, plan["microphone"], plan["audio"], trajectory,
                         run_seed)
    rows = []
    for window in plan["windows"]:
        frontends = {}
        for label, cfg in plan["frontends"].items():
            fe_cfg = dict(cfg)
            if fe_cfg.get("type") == "oracle":
                fe_cfg.setdefault("source", list(truth))
                fe_cfg.setdefault("seed", run_seed)
            frontends[label] = _frontend(fe_cfg)
        backends = build_backends(plan["backends"])
        result = localize_recording(frontends, backends, recording.audio, recording.fs, recording.trajectory.times,
                                    recording.trajectory.poses, window=window, hop=plan["pipeline"]["hop"],
                                    sensor_offset=plan["microphone"]["offset"],
                                    start_time=float(recording.trajectory.times[0]),
                                    chunk_seconds=plan["pipeline"]["chunk"], routes=plan["routes"],
                                    every=plan.get("every"))
        scores = score_traces(result, truth, plan["scoring"]["radius"],
                              start_time=float(recording.trajectory.times[0]))
        for name, sc in scores.items():
            stats = _stats_of(result, result.traces[name].frontends)
            final = sc.get("final_position") or (np.nan, np.nan)
            rows.append({
                "room": room["name"], "rt60_s": room["rt60"], "source": s, "source_x": truth[0],
                "source_y": truth[1], "trajectory": t, "seed": seed, "window_s": window, "backend": name,
                "final_error_m": sc.get("final_error_m"), "mean_error_m": sc.get("mean_error_m"),
                "median_error_m": sc.get("median_error_m"), "convergence_time_s": sc.get("convergence_time_s"),
                "final_x": final[0], "final_y": final[1], "final_sigma_m": sc.get("final_sigma_m"),
                "final_nees": sc.get("final_nees"), "update_cost_us": sc.get("update_cost_us"),
                "updates": sc.get("updates"), "failures": sc.get("failures"), "segments": stats.segments,
                "rejected": stats.rejected,
                "frontend_ms_per_segment": 1e3 * stats.frontend_seconds / max(stats.segments, 1),
            })
    return rows


def _stats_of(result: Any, labels: Any) -> Any:
    """The stream counters of a backend's front-ends, summed (segments, rejections, front-end time)."""
    from .pipeline import StreamStats

    total = StreamStats()
    for label in labels:
        s = result.reports[label].stats
        total.segments += s.segments
        total.rejected += s.rejected
        total.frontend_seconds += s.frontend_seconds
    return total


def _run_unit_star(job: tuple[Mapping[str, Any], tuple[int, str, str, int]]) -> list[dict[str, Any]]:
    return run_unit(*job)


def _num(v: Any) -> float:
    return float("nan") if v is None else float(v)


def summary_table(rows: list[dict[str, Any]], radius: float) -> str:
    """Markdown table, backend x window: runs, mean/median final error, mean time-averaged error, median
    convergence time (runs that never converged count as not converged), median final NEES and the runs
    whose final NEES is within the chi-square(2) 99 % bound (:data:`mono_ssl.scoring.NEES_BOUND`)."""
    import numpy as np

    from .scoring import NEES_BOUND

    keys: list[tuple[str, float]] = []
    for row in rows:
        k = (row["backend"], row["window_s"])
        if k not in keys:
            keys.append(k)
    keys.sort(key=lambda k: ([r["backend"] for r in rows].index(k[0]), k[1]))
    lines = [f"| backend | window (s) | runs | mean final error (m) | median final error (m) | "
             f"mean time-avg error (m) | converged <= {radius:g} m | median convergence time (s) | "
             f"median final NEES | NEES <= {NEES_BOUND:.2f} |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for backend, window in keys:
        sel = [r for r in rows if r["backend"] == backend and r["window_s"] == window]
        final = np.array([_num(r["final_error_m"]) for r in sel])
        mean = np.array([_num(r["mean_error_m"]) for r in sel])
        conv = np.array([_num(r["convergence_time_s"]) for r in sel])
        ok = np.isfinite(conv)
        med_conv = f"{np.median(conv[ok]):.1f}" if ok.any() else "—"
        fin = final[np.isfinite(final)]
        nees = np.array([_num(r["final_nees"]) for r in sel])
        nees = nees[np.isfinite(nees)]
        nees_txt = f"{np.median(nees):.3g} | {int((nees <= NEES_BOUND).sum())}/{len(nees)}" if len(nees) else "— | —"
        lines.append(f"| {backend} | {window:g} | {len(sel)} | {np.mean(fin):.3f} | {np.median(fin):.3f} | "
                     f"{np.nanmean(mean):.3f} | {int(ok.sum())}/{len(sel)} | {med_conv} | {nees_txt} |" if len(fin)
                     else f"| {backend} | {window:g} | {len(sel)} | — | — | — | 0/{len(sel)} | — | — | — |")
    return "\n".join(lines)


#: The paper's real-robot figures (Table IV: EKF, source at (2, 3) m, mean over five recordings), m.
PAPER_TABLE_IV = {0.2: 0.786, 0.4: 0.585, 0.6: 0.587, 0.8: 0.586}


def source_table(rows: list[dict[str, Any]]) -> str:
    """Markdown table, backend x source location: mean final error (m) over every window and seed."""
    import numpy as np

    backends = list(dict.fromkeys(r["backend"] for r in rows))
    where = {r["source"]: (r["source_x"], r["source_y"]) for r in rows}
    lines = ["| backend | " + " | ".join(f"{s} ({x:g}, {y:g})" for s, (x, y) in where.items()) + " |",
             "|---|" + "---|" * len(where)]
    sources = list(where)
    for b in backends:
        cells = []
        for s in sources:
            v = np.array([_num(r["final_error_m"]) for r in rows if r["backend"] == b and r["source"] == s])
            v = v[np.isfinite(v)]
            cells.append(f"{np.mean(v):.3f}" if len(v) else "—")
        lines.append(f"| {b} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paper_note(windows: list[float]) -> str:
    known = [w for w in windows if w in PAPER_TABLE_IV]
    if not known:
        return ""
    figures = ", ".join(f"{w:g} s: {PAPER_TABLE_IV[w]:.3f} m" for w in known)
    return (f"For reference, the paper's real-robot MAE (Table IV; EKF, one room, source at (2, 3) m): {figures}.")


def run_units(plan: Mapping[str, Any], todo: list[tuple[int, str, str, int]], workers: int,
              progress: bool = True) -> list[dict[str, Any]]:
    """Every unit of ``todo`` run (in ``workers`` processes when more than one), rows in the order of
    ``todo``, then window, then backend."""
    import multiprocessing as mp

    from tqdm import tqdm

    rows: list[dict[str, Any]] = []
    jobs = [(plan, u) for u in todo]
    if workers == 1:
        for job in tqdm(jobs, desc="compare", unit="rec", disable=not progress):
            rows += run_unit(*job)
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            for part in tqdm(pool.imap_unordered(_run_unit_star, jobs), total=len(jobs), desc="compare", unit="rec",
                             disable=not progress):
                rows += part
    order = {u: i for i, u in enumerate(todo)}
    windows = plan["windows"]
    backends = list(plan["backends"])
    rows.sort(key=lambda r: (order[(int(r["room"][4:]), r["source"], r["trajectory"], r["seed"])],
                             windows.index(r["window_s"]), backends.index(r["backend"])))
    return rows


def write_outputs(out_dir: Path, config_path: str | Path, plan: Mapping[str, Any], rows: list[dict[str, Any]],
                  recordings: int, elapsed: float, workers: int) -> str:
    """``runs.csv``, ``summary.md`` and ``boxes.png`` in ``out_dir``; returns the summary table."""
    import csv

    from . import plots

    with open(out_dir / "runs.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if row[k] is None else row[k]) for k in CSV_COLUMNS})
    table = summary_table(rows, plan["scoring"]["radius"])
    (out_dir / "summary.md").write_text(
        f"# mono-ssl compare: {config_path}\n\n{recordings} recordings (rooms x sources x trajectories x seeds), "
        f"front-end {plan['frontend'].get('type')!r}; {elapsed:.0f} s on {workers} worker(s).\n\n{table}\n\n"
        f"{paper_note(plan['windows'])}\n\nMean final error (m) by source location, over every window and seed:\n\n"
        f"{source_table(rows)}\n")
    groups: dict[str, dict[str, list[float]]] = {}
    for row in rows:
        g = groups.setdefault(f"{row['window_s']:g} s", {})
        g.setdefault(row["backend"], []).append(_num(row["final_error_m"]))
    plots.plot_boxes(out_dir / "boxes.png", groups, ylabel="final error (m)", xlabel="window length",
                     title=f"final error by window length ({recordings} recordings)")
    return table
