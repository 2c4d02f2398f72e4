"""``mono-ssl localize``: localise a sound source from a real recording and the robot's poses.

Audio: a WAV (or any soundfile format) file; a multichannel file gives the configured channel. Poses:
a ``time,x,y,theta`` CSV or a TUM trajectory file, on the same clock as the audio (``audio.start_time``
is the time of the first sample). Writes the demo's outputs; errors appear only where the config gives
the true source (``truth:``).
"""

from __future__ import annotations

import argparse
from typing import Any

DEFAULT_CONFIG = "localize"
LOCALIZE_KEYS = ("audio", "poses", "microphone", "pipeline", "frontend", "frontends", "backends", "truth",
                 "scoring")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--audio", required=True, metavar="REC.wav", help="the recording (WAV, FLAC, ...)")
    parser.add_argument("--poses", required=True, metavar="POSES.csv",
                        help="robot poses: CSV with header time,x,y,theta, or a TUM trajectory file")
    parser.add_argument("--config", default=DEFAULT_CONFIG, metavar="CONFIG.yaml",
                        help="front-end, backends and pipeline settings (default: the shipped localize.yaml)")
    parser.add_argument("--out", default="out/localize", metavar="DIR", help="output directory (default: out/localize)")
    parser.add_argument("--backend", action="extend", nargs="+", metavar="NAME", dest="backends",
                        help="run only these backends of the config (labels under 'backends:')")
    parser.add_argument("--threads", type=int, default=1, metavar="N", help="torch threads for the front-end "
                        "(default 1)")


def _params() -> dict[str, dict[str, Any]]:
    from mono_ssl.config import Param, non_negative

    return {
        "audio": {"channel": Param(0, "int", "channel of a multichannel file (0-based)", check=non_negative,
                                   check_doc=">= 0"),
                  "start_time": Param(0.0, "float", "time of the first audio sample on the poses' clock, s")},
        "poses": {"format": Param("auto", "str", "poses file format", choices=("auto", "csv", "tum"))},
    }


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from mono_ssl.config import load_config, parse_params, section
    from mono_ssl.errors import UserError
    from mono_ssl.geometry import sensor_positions
    from mono_ssl.io import read_poses, read_wav
    from mono_ssl.paths import find_config
    from mono_ssl.pipeline import localize_recording

    from .demo import (
        add_rtf,
        backend_configs,
        build_backends,
        build_frontends,
        check_keys,
        frontend_configs,
        frontend_payload,
        frontend_seconds_per_segment,
        limit_threads,
        parse_section,
        results_table,
        score_traces,
        select_backends,
        split_routes,
        used_frontends,
        vector_key,
        write_outputs,
    )

    path = find_config(args.config)
    config = load_config(path)
    owner = str(path)
    check_keys(config, LOCALIZE_KEYS, owner)
    declared = _params()
    audio_cfg = parse_params(declared["audio"], section(config, "audio", owner, required=False) or {},
                             owner="section 'audio'", ignore=())
    poses_cfg = parse_params(declared["poses"], section(config, "poses", owner, required=False) or {},
                             owner="section 'poses'", ignore=())
    mic = parse_section(config, "microphone", owner, required=False)
    pipe = parse_section(config, "pipeline", owner, required=False)
    scoring = parse_section(config, "scoring", owner, required=False)
    truth = vector_key(config, "truth", 2, None, owner) if config.get("truth") is not None else None
    fe_cfgs = frontend_configs(config, owner, truth=truth)
    all_backends, all_routes = split_routes(backend_configs(config, owner), list(fe_cfgs))
    backend_cfgs = select_backends(all_backends, args.backends)
    routes = {name: labels for name, labels in all_routes.items() if name in backend_cfgs}
    frontends = build_frontends(used_frontends(fe_cfgs, backend_cfgs, routes))
    limit_threads(args.threads)
    backends = build_backends(backend_cfgs)

    audio, fs = read_wav(args.audio, channel=audio_cfg["channel"])
    trajectory = read_poses(args.poses, format=poses_cfg["format"])
    start = audio_cfg["start_time"]
    end = start + len(audio) / fs
    if trajectory.times[-1] < start + pipe["window"] / 2 or trajectory.times[0] > end - pipe["window"] / 2:
        raise UserError(f"the poses ({trajectory.times[0]:.3f}..{trajectory.times[-1]:.3f} s) do not overlap the "
                        f"audio ({start:.3f}..{end:.3f} s); set audio.start_time to the first sample's time "
                        f"on the poses' clock")

    tic = time.perf_counter()
    result = localize_recording(frontends, backends, audio, fs, trajectory.times, trajectory.poses,
                                window=pipe["window"], hop=pipe["hop"], sensor_offset=mic["offset"],
                                start_time=start, chunk_seconds=pipe["chunk"], routes=routes)
    loop_s = time.perf_counter() - tic
    if not result.measurements:
        raise UserError(f"no range measurements from {args.audio}: {result.report.summary()}")
    scores = score_traces(result, truth, scoring["radius"], start_time=start)
    per_segment = frontend_seconds_per_segment(result)
    add_rtf(scores, result, per_segment, pipe["hop"])
    payload = {
        "command": "localize", "config": str(path), "audio": str(args.audio), "poses": str(args.poses),
        "fs": fs, "channel": audio_cfg["channel"], "truth": None if truth is None else {"source": list(truth)},
        **frontend_payload(fe_cfgs, frontends, result), "pipeline": pipe,
        "unposed_segments": len(result.report.unposed_times),
        "timing": {"localisation_s": loop_s, "audio_s": result.audio_seconds,
                   "frontend_ms_per_segment": {k: 1e3 * v for k, v in per_segment.items()}},
    }
    out_dir = Path(args.out)
    robot_xy = sensor_positions(trajectory.poses, mic["offset"])
    write_outputs(out_dir, result, scores, payload, robot_xy, truth, scoring["radius"],
                  title=f"{Path(args.audio).name}: window {pipe['window']} s, front-ends {', '.join(frontends)}")
    print(f"{args.audio}: {result.audio_seconds:.1f} s at {fs} Hz")
    for label, report in result.reports.items():
        print(f"front-end {label!r}: {report.summary()}")
    print(results_table(scores, scoring["radius"], with_truth=truth is not None))
    print(f"localisation {loop_s:.1f} s; wrote {out_dir / 'results.json'}, estimates.csv, trajectory.png"
          + (", error_vs_time.png" if truth is not None else ""))
    return 0
