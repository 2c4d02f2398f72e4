"""Scenes: the configuration of a localisation run, its simulation, and its scoring and outputs.

A *scene* is what ``configs/demo.yaml`` describes: a room, a source, a microphone on a robot that follows a
trajectory, the audio, the pipeline's window and hop, the front-ends and the backends, and the scoring
radius. This module declares those sections and parses them (every key checked, defaults filled in),
builds the front-ends and backends they name, simulates the recording, scores each backend's trace
against the true source, and writes ``results.json``, ``estimates.csv`` and the plots. The ``demo``,
``compare`` and ``localize`` commands and the benchmarks are thin layers over it.

Heavy modules (torch, gtsam, the simulator, matplotlib) are imported inside the functions that need them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .trajectories import build_trajectory


def check_threads(n: int) -> int:
    """``n`` if it is a usable thread count (>= 1), else a :class:`~mono_ssl.errors.UserError`."""
    from .errors import UserError

    if n < 1:
        raise UserError(f"--threads must be >= 1, got {n}")
    return n


def limit_threads(n: int) -> None:
    """Run torch (if a front-end loaded it) on ``n`` intra-op threads.

    One 0.2 s segment is about 17 M multiply-accumulates, too little work to share between threads
    without losing more to synchronisation than it gains, so the online loop runs single-threaded by
    default.
    """
    import sys

    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(check_threads(n))


def section_params() -> dict[str, dict[str, Any]]:
    """The declared parameters of the scene sections (room, source, microphone, audio, pipeline, scoring)."""
    from .config import Param, positive

    def vec_positive(v: Sequence[float]) -> bool:
        return all(x > 0 for x in v)

    return {
        "room": {
            "dim": Param(kind="vector", length=3, doc="room size (Lx, Ly, Lz), m", check=vec_positive,
                         check_doc="three numbers > 0"),
            "rt60": Param(kind="float", doc="reverberation time T60, s", check=positive, check_doc="> 0"),
            "calibrate_t60": Param(False, "bool", "make the simulated RIRs' measured T60 match rt60"),
            "frame_origin": Param(None, "vector", "this room's global-frame origin (overrides frame_origin)",
                                  length=3, nullable=True),
        },
        "source": {
            "position": Param(kind="vector", length=2, doc="source (x, y) in the global frame, m"),
            "height": Param(1.2, "float", "source height above the floor, m", check=positive, check_doc="> 0"),
        },
        "microphone": {
            "offset": Param((0.0, 0.0), "vector", "microphone (x, y) in the robot frame, m", length=2),
            "height": Param(1.5, "float", "microphone height above the floor, m", check=positive, check_doc="> 0"),
        },
        "audio": {
            "fs": Param(16000, "int", "sampling rate, Hz", check=positive, check_doc="> 0"),
            "snr_db": Param(None, "float", "sensor noise SNR, dB (null: no noise)", nullable=True),
            "update_interval": Param(0.1, "float", "how often the simulated RIR follows the microphone, s",
                                     check=positive, check_doc="> 0"),
            "source_clock_ppm": Param(0.0, "float", "how fast the loudspeaker's clock runs against the "
                                      "microphone's, ppm (acts on the emitted chirp)"),
            "source_phase": Param(None, "float", "the loudspeaker's start phase, s into a period (null: drawn "
                                  "from the seed)", nullable=True),
        },
        "pipeline": {
            "window": Param(0.2, "float", "segment length fed to the front-end, s", check=positive, check_doc="> 0"),
            "hop": Param(0.1, "float", "time between segments, s", check=positive, check_doc="> 0"),
            "chunk": Param(None, "float", "audio chunk size fed to the pipeline, s (null: the hop)",
                           check=positive, check_doc="> 0", nullable=True),
        },
        "scoring": {
            "radius": Param(0.5, "float", "convergence radius, m", check=positive, check_doc="> 0"),
        },
    }


def parse_section(config: Mapping[str, Any], key: str, owner: str, required: bool = True) -> dict[str, Any]:
    """Section ``key`` of ``config`` checked against its declaration (defaults filled in)."""
    from .config import owner_suffix, parse_params, section

    sec = section(config, key, owner, required=required)
    return parse_params(section_params()[key], sec if sec is not None else {},
                        owner=f"section {key!r}{owner_suffix(config, owner, 'of')}",
                        ignore=())



def named_section(config: Mapping[str, Any], key: str, owner: str, what: str) -> Mapping[str, Any]:
    """Section ``key`` of ``config`` (label: component); ConfigError if it is missing or names no ``what``."""
    from .config import section, where
    from .errors import ConfigError

    sec = section(config, key, owner)
    assert sec is not None
    if not sec:
        raise ConfigError(f"{where(config, key)}: section {key!r} of {owner} names no {what}")
    return sec


def backend_configs(config: Mapping[str, Any], owner: str) -> dict[str, Mapping[str, Any]]:
    """The ``backends:`` section: label -> backend config. A value is a mapping with ``type:``, or a string:
    a YAML file, a shipped ``configs/backends/<name>.yaml``, or a backend type."""
    from .config import where
    from .errors import ConfigError
    from .paths import resolve_backend_config
    from .registry import names

    sec = named_section(config, "backends", owner, "backend")
    out: dict[str, Mapping[str, Any]] = {}
    for label, value in sec.items():
        if isinstance(value, Mapping):
            out[str(label)] = value
            continue
        if not isinstance(value, str):
            raise ConfigError(f"{where(sec, label)}: backend {label!r} must be a mapping with 'type' or the name "
                              f"of a backend config, got {value!r}")
        resolved = resolve_backend_config(value)
        if resolved is None:
            raise ConfigError(f"{where(sec, label)}: backend {label!r}: {value!r} is neither a backend config nor "
                              f"a backend type; types: {', '.join(names('backend'))}")
        out[str(label)] = resolved
    return out


def select_backends(configs: dict[str, Any], wanted: Sequence[str] | None) -> dict[str, Any]:
    """``configs`` restricted to the labels in ``wanted`` (all when None), in the given order."""
    from .errors import UserError

    if not wanted:
        return configs
    unknown = [w for w in wanted if w not in configs]
    if unknown:
        raise UserError(f"--backend {' '.join(unknown)}: not in the config's backends; choose from "
                        f"{', '.join(configs)}")
    return {w: configs[w] for w in wanted}


def build_backends(configs: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Fresh backends from label -> config."""
    from .registry import build_backend

    return {label: build_backend(cfg) for label, cfg in configs.items()}


def frontend_config(config: Mapping[str, Any], owner: str, truth: Sequence[float] | None = None,
                    seed: int | None = None) -> dict[str, Any]:
    """The ``frontend:`` section; an ``oracle`` without ``source`` gets the true source (and the run's seed)."""
    from .config import section

    sec = section(config, "frontend", owner)
    assert sec is not None
    return _with_truth(dict(sec), truth, seed)


def _with_truth(out: dict[str, Any], truth: Sequence[float] | None, seed: int | None) -> dict[str, Any]:
    if out.get("type") == "oracle":
        if "source" not in out and truth is not None:
            out["source"] = [float(truth[0]), float(truth[1])]
        if "seed" not in out and seed is not None:
            out["seed"] = int(seed)
    return out


def frontend_configs(config: Mapping[str, Any], owner: str, truth: Sequence[float] | None = None,
                     seed: int | None = None) -> dict[str, dict[str, Any]]:
    """label -> front-end config, from ``frontend:`` (one, labelled by its type) or ``frontends:`` (label:
    config, several side by side on the same segments); exactly one of the two."""
    from .config import where
    from .errors import ConfigError

    if ("frontend" in config) == ("frontends" in config):
        raise ConfigError(f"{where(config)}: {owner} needs exactly one of 'frontend' (one front-end) and "
                          f"'frontends' (label: front-end, several)")
    if "frontend" in config:
        single = frontend_config(config, owner, truth, seed)
        return {str(single.get("type", "frontend")): single}
    sec = named_section(config, "frontends", owner, "front-end")
    out: dict[str, dict[str, Any]] = {}
    for label, value in sec.items():
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where(sec, label)}: front-end {label!r} must be a mapping with 'type', got {value!r}")
        out[str(label)] = _with_truth(dict(value), truth, seed)
    return out


def split_routes(configs: Mapping[str, Mapping[str, Any]], frontends: Sequence[str]
                 ) -> tuple[dict[str, Mapping[str, Any]], dict[str, Any]]:
    """Backend configs without their routing keys, and label -> its route: the front-end labels it named in
    ``frontends:`` (a backend that names none takes every front-end's measurements), as a list, or, when
    it also gives ``sigma_scale: {front-end label: factor}``, as a mapping label -> factor (1 where not
    given) that :func:`mono_ssl.pipeline.localize_recording` applies to those measurements' sigmas."""
    from .config import where
    from .errors import ConfigError

    out: dict[str, Mapping[str, Any]] = {}
    routes: dict[str, Any] = {}
    for label, cfg in configs.items():
        if "frontends" not in cfg:
            if "sigma_scale" in cfg:
                raise ConfigError(f"{where(cfg, 'sigma_scale')}: key 'sigma_scale' of backend {label!r} needs "
                                  f"'frontends' (the front-ends whose sigmas it scales)")
            out[label] = cfg
            continue
        wanted = cfg["frontends"]
        if isinstance(wanted, str):
            wanted = [wanted]
        if (not isinstance(wanted, Sequence) or not wanted
                or any(not isinstance(w, str) or w not in frontends for w in wanted)):
            raise ConfigError(f"{where(cfg, 'frontends')}: key 'frontends' of backend {label!r} must list front-end "
                              f"labels from {', '.join(map(repr, frontends))}; got {cfg['frontends']!r}")
        routes[label] = list(wanted)
        if "sigma_scale" in cfg:
            scales = cfg["sigma_scale"]
            if (not isinstance(scales, Mapping) or any(k not in wanted for k in scales)
                    or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0
                           for v in scales.values())):
                raise ConfigError(f"{where(cfg, 'sigma_scale')}: key 'sigma_scale' of backend {label!r} must map "
                                  f"some of its front-ends {', '.join(map(repr, wanted))} to factors > 0; got "
                                  f"{scales!r}")
            routes[label] = {w: float(scales.get(w, 1.0)) for w in wanted}
        out[label] = {k: v for k, v in cfg.items() if k not in ("frontends", "sigma_scale")}
    return out, routes


#: The key of a front-end entry that the pipeline reads (how often the front-end runs), not the front-end.
EVERY_KEY = "every"


def frontend_every(configs: Mapping[str, Mapping[str, Any]]) -> dict[str, int]:
    """label -> ``every`` of the front-end entries that give it: the front-end runs on every ``k``-th
    segment only (:class:`mono_ssl.pipeline.MultiStream`). ConfigError for anything but a whole number >= 1."""
    from .config import where
    from .errors import ConfigError

    out: dict[str, int] = {}
    for label, cfg in configs.items():
        if EVERY_KEY not in cfg:
            continue
        k = cfg[EVERY_KEY]
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ConfigError(f"{where(cfg, EVERY_KEY)}: key 'every' of front-end {label!r} must be a whole number "
                              f"of segments >= 1 (the front-end runs on every k-th segment), got {k!r}")
        out[label] = k
    return out


def build_frontends(configs: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Fresh front-ends from label -> config (the pipeline's ``every`` key is not theirs: see
    :func:`frontend_every`)."""
    from .registry import build_frontend

    return {label: build_frontend({k: v for k, v in cfg.items() if k != EVERY_KEY}) for label, cfg in configs.items()}


def frontend_runner(frontend: Any) -> str | None:
    """What runs a neural front-end's segments one at a time (``OnnxRunner``, ``RecursiveScriptModule``, ...),
    for results.json; None for front-ends without a network."""
    describe = getattr(frontend, "describe", None)
    return describe().get("small_batch_runner") if describe is not None else None


def used_frontends(configs: Mapping[str, Any], backends: Mapping[str, Any], routes: Mapping[str, Sequence[str]]
                   ) -> dict[str, Any]:
    """The front-end configs some selected backend takes measurements from (all, if one names none)."""
    if any(name not in routes for name in backends):
        return dict(configs)
    wanted = {label for name in backends for label in routes[name]}
    return {label: cfg for label, cfg in configs.items() if label in wanted}


def frontend_seconds_per_segment(result: Any) -> dict[str, float]:
    """Front-end label -> its wall time per segment (s)."""
    return {label: report.stats.frontend_seconds / max(report.stats.segments, 1)
            for label, report in result.reports.items()}


def add_rtf(scores: Mapping[str, dict[str, Any]], result: Any, hop: float) -> None:
    """Each backend's real-time factor: its front-ends' time and its updates' time over the run, per hop
    (``result.hops``: a front-end that ran on every ``k``-th segment only has fewer segments), over the hop."""
    hops = result.hops
    for name, row in scores.items():
        trace = result.traces[name]
        if row.get("update_cost_us") is None or hops == 0:
            row["rtf"] = None
            continue
        frontend_s = sum(result.reports[label].stats.frontend_seconds for label in trace.frontends)
        row["rtf"] = (frontend_s + sum(trace.update_seconds) + trace.failed_seconds) / hops / hop


def frontend_payload(configs: Mapping[str, Any], frontends: Mapping[str, Any], result: Any) -> dict[str, Any]:
    """results.json's front-end part: the first front-end's config and runner as ``frontend`` and
    ``frontend_runner``, the first's stream counters as ``stream``, and all of them by label."""
    first = next(iter(frontends))
    return {"frontend": configs[first], "frontend_runner": frontend_runner(frontends[first]),
            "stream": result.reports[first].stats.as_dict(),
            "frontends": {label: {"config": configs[label], "runner": frontend_runner(fe),
                                  "stream": result.reports[label].stats.as_dict()}
                          for label, fe in frontends.items()}}


def stream_summary(result: Any, per_segment: Mapping[str, float]) -> str:
    """One line per front-end: measurements, rejections and cost per segment."""
    lines = []
    for label, report in result.reports.items():
        s = report.stats
        lines.append(f"front-end {label!r}: {s.measured} measurements from {s.segments} segments ({s.rejected} "
                     f"rejected, {s.without_pose} without a pose), {1e3 * per_segment[label]:.2f} ms per segment")
    return "\n".join(lines)


def check_keys(config: Mapping[str, Any], allowed: Sequence[str], owner: str) -> None:
    """ConfigError for a top-level key not in ``allowed``."""
    from .config import owner_suffix, where
    from .errors import ConfigError

    for key in config:
        if key not in allowed:
            raise ConfigError(f"{where(config, key)}: unknown key {key!r}{owner_suffix(config, owner, 'in')}; "
                              f"allowed keys: {', '.join(sorted(allowed))}")


def int_key(config: Mapping[str, Any], key: str, default: int, owner: str) -> int:
    from .config import Param, parse_params

    return parse_params({key: Param(default, "int", key)}, {key: config[key]} if key in config else {}, owner)[key]


def vector_key(config: Mapping[str, Any], key: str, length: int, default: Any, owner: str) -> Any:
    from .config import Param, parse_params

    sub = {key: config[key]} if key in config else {}
    return parse_params({key: Param(default, "vector", key, length=length)}, sub, owner)[key]


# --------------------------------------------------------------------------- simulation + scoring
def simulate(room: Mapping[str, Any], frame_origin: Sequence[float], source: Mapping[str, Any],
             mic: Mapping[str, Any], audio: Mapping[str, Any], trajectory: Any, seed: int) -> Any:
    """A simulated recording (``mono_ssl.sim.simulate_recording``) of the scene."""
    from .errors import ConfigError, MeasurementError, UserError

    try:
        from .sim import simulate_recording
        from .sim.recording import global_to_room
    except ImportError as exc:
        raise UserError(f"the simulator (mono_ssl.sim) is not available: {exc}") from None
    # The config gives the source in the global frame (the paper's convention); the simulator wants room
    # coordinates.
    x, y = global_to_room(tuple(frame_origin), source["position"])
    try:
        return simulate_recording(room["dim"], room["rt60"], (float(x), float(y), source["height"]), trajectory,
                                  mic_offset=mic["offset"], mic_height=mic["height"], frame_origin=tuple(frame_origin),
                                  fs=audio["fs"], snr_db=audio["snr_db"], seed=seed,
                                  calibrate_t60=room["calibrate_t60"], update_interval=audio["update_interval"],
                                  source_clock_ppm=audio["source_clock_ppm"], source_phase=audio["source_phase"])
    except (MeasurementError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"the scene cannot be simulated: {exc}") from None


#: The figures of a run that mean nothing while a backend's estimate is still its prior.
UNINITIALISED_NONE = ("final_error_m", "mean_error_m", "median_error_m", "convergence_time_s", "final_nees",
                      "final_sigma_m", "consistent")


def score_traces(result: Any, truth: Sequence[float] | None, radius: float, start_time: float = 0.0
                 ) -> dict[str, dict[str, Any]]:
    """Per backend: the run's score (with truth) or its truth-free summary, plus failure counts, the
    front-ends it took, ``initialised`` (False: its estimate is still its prior, and the error figures of
    :data:`UNINITIALISED_NONE` are None), its ``clock`` estimate where it has one, and its own innovation
    consistency check (``innovation_check``) where it makes one."""
    from .scoring import score_run, summarise_run

    out: dict[str, dict[str, Any]] = {}
    for name, trace in result.traces.items():
        times, positions, covs = trace.arrays()
        row: dict[str, Any]
        if len(times) == 0:
            row = {"final_position": None, "updates": 0}
            if truth is not None:
                row.update(final_error_m=None, mean_error_m=None, median_error_m=None, convergence_time_s=None)
        elif truth is not None:
            row = score_run(times, positions, truth, covs, trace.update_seconds, radius, start_time).as_dict()
        else:
            row = summarise_run(times, positions, covs, trace.update_seconds)
        row["final_position"] = list(row["final_position"]) if row.get("final_position") is not None else None
        row["failures"] = trace.failures
        row["last_error"] = trace.last_error
        row["frontends"] = list(trace.frontends)
        row["initialised"] = bool(trace.final_info.get("initialised", bool(len(times))))
        if not row["initialised"]:  # the estimate is the backend's prior: no error figures from it
            for key in UNINITIALISED_NONE:
                if key in row:
                    row[key] = None
        if "clock" in trace.final_info:
            row["clock"] = trace.final_info["clock"]
        if "consistency" in trace.final_info:  # the backend's own, truth-free check of its innovations
            row["innovation_check"] = trace.final_info["consistency"]
        row["update_cost_max_us"] = max(trace.update_seconds) * 1e6 if trace.update_seconds else None
        out[name] = row
    return out


def _fmt(value: Any, spec: str) -> str:
    return "—" if value is None else format(value, spec)


def results_table(scores: Mapping[str, Mapping[str, Any]], radius: float, with_truth: bool = True) -> str:
    """The printed table: one row per backend. With truth, the final NEES is marked ``inconsistent`` beyond
    the chi-square(2) 99 % bound (``consistent`` False in the scores)."""
    if with_truth:
        head = ["backend", "final error (m)", "mean error (m)", f"converged <= {radius:g} m (s)", "final NEES",
                "cost/update (us)", "final estimate (m)"]
    else:
        head = ["backend", "final estimate (m)", "2-sigma (m)", "cost/update (us)", "updates"]
    rows = []
    for name, s in scores.items():
        pos = s.get("final_position")
        pos_txt = "—" if pos is None else f"({pos[0]:.2f}, {pos[1]:.2f})"
        if not s.get("initialised", True):
            pos_txt = "not initialised"
        if with_truth:
            conv = s.get("convergence_time_s")
            nees = _fmt(s.get("final_nees"), ".3g") + (" inconsistent" if s.get("consistent") is False else "")
            rows.append([name, _fmt(s.get("final_error_m"), ".3f"), _fmt(s.get("mean_error_m"), ".3f"),
                         "never" if conv is None and s.get("updates") and s.get("initialised", True)
                         else _fmt(conv, ".1f"), nees,
                         _fmt(s.get("update_cost_us"), ".1f"), pos_txt])
        else:
            sig = s.get("final_sigma_m")
            rows.append([name, pos_txt, _fmt(None if sig is None else 2 * sig, ".3f"),
                         _fmt(s.get("update_cost_us"), ".1f"), str(s.get("updates", 0))])
    widths = [max(len(str(r[i])) for r in [head, *rows]) for i in range(len(head))]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(r, widths)).rstrip() for r in [head, *rows]]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)



def write_outputs(out_dir: Path, result: Any, scores: Mapping[str, Any], payload: dict[str, Any],
                  robot_xy: Any, truth: Sequence[float] | None, radius: float, title: str) -> list[Path]:
    """Write ``results.json``, ``estimates.csv`` and the plots (error-vs-time only with truth) into
    ``out_dir``; returns the paths written. The plots draw each backend from its first estimate made from
    measurements, and leave out a backend still at its prior."""
    import csv
    import json

    import numpy as np

    from . import plots
    from .config import plain
    from .paths import prepare_output_dir
    from .scoring import errors_over_time

    prepare_output_dir(out_dir)
    payload = dict(payload)
    payload["backends"] = scores
    (out_dir / "results.json").write_text(json.dumps(plain(payload), indent=2, default=str) + "\n")
    with open(out_dir / "estimates.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["backend", "time", "x", "y", "cov_xx", "cov_xy", "cov_yy"]
                        + (["error_m"] if truth is not None else []))
        for name, trace in result.traces.items():
            times, pos, cov = trace.arrays()
            err = errors_over_time(pos, truth) if truth is not None else None
            for i in range(len(times)):
                row = [name, f"{times[i]:.4f}", f"{pos[i, 0]:.5f}", f"{pos[i, 1]:.5f}", f"{cov[i, 0, 0]:.6g}",
                       f"{cov[i, 0, 1]:.6g}", f"{cov[i, 1, 1]:.6g}"]
                writer.writerow(row + ([f"{err[i]:.5f}"] if err is not None else []))
    finals, tracks, series = plot_inputs(result, scores, truth)
    written = [out_dir / "results.json", out_dir / "estimates.csv",
               plots.plot_trajectory(out_dir / "trajectory.png", np.asarray(robot_xy), finals, truth=truth,
                                     tracks=tracks, title=title)]
    if truth is not None:
        written.append(plots.plot_error_vs_time(out_dir / "error_vs_time.png", series, radius=radius))
    return written


def wrote_line(paths: Sequence[Path]) -> str:
    """``wrote DIR/first, second, ...``: the files an output directory received, the first with its path."""
    first, *rest = paths
    return "wrote " + ", ".join([str(first), *(p.name for p in rest)])


def plot_inputs(result: Any, scores: Mapping[str, Any], truth: Sequence[float] | None
                ) -> tuple[dict[str, tuple[Any, Any]], dict[str, Any], dict[str, tuple[Any, Any]]]:
    """What the plots draw per backend: the final ``(position, covariance)``, the track of positions and,
    with truth, ``(times, errors)``, each from the first estimate made from measurements; a backend still
    at its prior is left out."""
    from .scoring import errors_over_time

    finals, tracks, series = {}, {}, {}
    for name, trace in result.traces.items():
        times, pos, cov = trace.arrays()
        first = trace.first_initialised()
        if first is None or not scores[name].get("initialised", True):
            continue
        finals[name] = (pos[-1], cov[-1])
        tracks[name] = pos[first:]
        if truth is not None:
            series[name] = (times[first:], errors_over_time(pos[first:], truth))
    return finals, tracks, series


# --------------------------------------------------------------------------- the demo's scene
DEMO_KEYS = ("room", "frame_origin", "source", "microphone", "trajectory", "audio", "seed", "pipeline", "frontend",
             "frontends", "backends", "scoring")


def parse_demo(config: Mapping[str, Any], owner: str) -> dict[str, Any]:
    """Check a demo config (every key) and return its parsed sections; builds nothing heavy."""
    from .config import section

    check_keys(config, DEMO_KEYS, owner)
    room = parse_section(config, "room", owner)
    source = parse_section(config, "source", owner)
    seed = int_key(config, "seed", 0, owner)
    plan = {
        "room": room, "source": source, "seed": seed,
        "microphone": parse_section(config, "microphone", owner, required=False),
        "audio": parse_section(config, "audio", owner, required=False),
        "pipeline": parse_section(config, "pipeline", owner, required=False),
        "scoring": parse_section(config, "scoring", owner, required=False),
        "frame_origin": room["frame_origin"] or vector_key(config, "frame_origin", 3, (0.0, 0.0, 0.0), owner),
        "trajectory": build_trajectory(section(config, "trajectory", owner), owner="section 'trajectory'"),
        "backends": backend_configs(config, owner),
        "frontends": frontend_configs(config, owner, truth=source["position"], seed=seed),
    }
    plan["backends"], plan["routes"] = split_routes(plan["backends"], list(plan["frontends"]))
    plan["every"] = frontend_every(plan["frontends"])
    return plan


def simulate_plan(plan: Mapping[str, Any]) -> Any:
    """The recording of a parsed demo scene (:func:`parse_demo`)."""
    return simulate(plan["room"], plan["frame_origin"], plan["source"], plan["microphone"], plan["audio"],
                    plan["trajectory"], plan["seed"])


def demo_payload(plan: Mapping[str, Any], config_path: str | Path, frontends: Mapping[str, Any], result: Any,
                 per_segment: Mapping[str, float], timing: Mapping[str, float]) -> dict[str, Any]:
    """results.json of a demo run, less the backends' scores (:func:`write_outputs` adds them)."""
    room, source, mic = plan["room"], plan["source"], plan["microphone"]
    return {
        "command": "demo", "config": str(config_path),
        "truth": {"source": list(source["position"]), "source_height_m": source["height"]},
        "scene": {"room_dim_m": list(room["dim"]), "rt60_s": room["rt60"], "calibrate_t60": room["calibrate_t60"],
                  "frame_origin": list(plan["frame_origin"]), "microphone_offset_m": list(mic["offset"]),
                  "microphone_height_m": mic["height"], "duration_s": plan["trajectory"].duration,
                  "seed": plan["seed"]},
        "source_clock_ppm": plan["audio"]["source_clock_ppm"],
        **frontend_payload(plan["frontends"], frontends, result),
        "pipeline": plan["pipeline"],
        "unposed_segments": len(result.report.unposed_times),
        "timing": {**timing, "audio_s": result.audio_seconds,
                   "frontend_ms_per_segment": {k: 1e3 * v for k, v in per_segment.items()}},
    }
