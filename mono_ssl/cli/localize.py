"""``mono-ssl localize``: localise a sound source from a real recording and the robot's poses.

Audio: a WAV (or any soundfile format) file; a multichannel file gives the configured channel. Poses:
a ``time,x,y,theta`` CSV or a TUM trajectory file, on the same clock as the audio (``audio.start_time``
is the time of the first sample). Or ``--bag``: a ROS 1 or ROS 2 bag holding the audio and the poses on
their own topics (:mod:`mono_ssl.bags`; ``--list`` shows its topics), the clock then coming from the bag;
``--write-bag`` writes the estimates back as a bag. Writes the demo's outputs; errors appear only where
the config gives the true source (``truth:``).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

DEFAULT_CONFIG = "localize"
LOCALIZE_KEYS = ("audio", "poses", "microphone", "pipeline", "frontend", "frontends", "backends", "truth",
                 "scoring")
AUDIO_TOPIC, POSE_TOPIC, ESTIMATE_TOPIC = "/audio", "/odom", "/mono_ssl/source"
BAG_ONLY = ("list", "audio_topic", "audio_info_topic", "pose_topic", "tf_frames", "write_bag", "estimate_topic")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--audio", metavar="REC.wav", help="the recording (WAV, FLAC, ...)")
    parser.add_argument("--poses", metavar="POSES.csv",
                        help="robot poses: CSV with header time,x,y,theta, or a TUM trajectory file")
    bag = parser.add_argument_group("ROS bag input (instead of --audio and --poses; needs the rosbags package)")
    bag.add_argument("--bag", metavar="BAG", help="a ROS 1 .bag, or a ROS 2 bag directory (or its .db3/.mcap file)")
    bag.add_argument("--list", action="store_true", help="print the bag's topics, types and message counts, and exit")
    bag.add_argument("--audio-topic", metavar="TOPIC", help="audio_common_msgs AudioData or AudioDataStamped "
                     f"topic (default {AUDIO_TOPIC})")
    bag.add_argument("--audio-info-topic", metavar="TOPIC", help="its AudioInfo topic (default: the bag's only one)")
    bag.add_argument("--pose-topic", metavar="TOPIC", help="Odometry, PoseStamped, PoseWithCovarianceStamped or "
                     f"TFMessage topic (default {POSE_TOPIC})")
    bag.add_argument("--tf-frames", nargs=2, metavar=("PARENT", "CHILD"),
                     help="the transform to read from a TFMessage pose topic, e.g. map base_link")
    bag.add_argument("--write-bag", metavar="OUT", help="also write the estimates as a bag: OUT.bag for ROS 1, "
                     "else a ROS 2 bag directory")
    bag.add_argument("--estimate-topic", metavar="TOPIC", help="topic prefix of the estimates bag: "
                     f"PREFIX/BACKEND (PointStamped) and PREFIX/BACKEND/covariance (PoseWithCovarianceStamped); "
                     f"default {ESTIMATE_TOPIC}")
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


def _check_inputs(args: argparse.Namespace) -> None:
    """One way to give the recording: ``--audio`` with ``--poses``, or ``--bag`` (and its options)."""
    from pathlib import Path

    from mono_ssl.errors import UserError

    files = [f"--{name}" for name in ("audio", "poses") if getattr(args, name) is not None]
    if args.bag is None:
        bag_only = ["--" + name.replace("_", "-") for name in BAG_ONLY if getattr(args, name) not in (None, False)]
        if bag_only:
            raise UserError(f"{', '.join(bag_only)} need{'s' if len(bag_only) == 1 else ''} --bag BAG")
        if len(files) != 2:
            raise UserError("give the recording as --audio REC.wav --poses POSES.csv, or as --bag BAG")
    elif files:
        raise UserError(f"--bag holds the audio and the poses: drop {' and '.join(files)}")
    elif args.write_bag is not None:
        from mono_ssl.bags import check_estimates_bag

        check_estimates_bag(Path(args.write_bag), args.estimate_topic or ESTIMATE_TOPIC)


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from mono_ssl import scene
    from mono_ssl.errors import UserError
    from mono_ssl.geometry import sensor_positions
    from mono_ssl.paths import prepare_output_dir
    from mono_ssl.pipeline import localize_recording

    _check_inputs(args)
    if args.list:
        from mono_ssl.bags import describe

        print(describe(args.bag))
        return 0
    scene.check_threads(args.threads)
    out_dir = prepare_output_dir(args.out)
    plan = _parse_config(args)
    pipe, mic = plan["pipeline"], plan["microphone"]
    audio, fs, trajectory, start, name, recording = _read_recording(args, plan)
    backend_cfgs = scene.select_backends(plan["backends"], args.backends)
    routes = {label: fes for label, fes in plan["routes"].items() if label in backend_cfgs}
    used = scene.used_frontends(plan["frontends"], backend_cfgs, routes)
    frontends, every = scene.build_frontends(used), scene.frontend_every(used)
    scene.limit_threads(args.threads)
    backends = scene.build_backends(backend_cfgs)

    tic = time.perf_counter()
    result = localize_recording(frontends, backends, audio, fs, trajectory.times, trajectory.poses,
                                window=pipe["window"], hop=pipe["hop"], sensor_offset=mic["offset"],
                                start_time=start, chunk_seconds=pipe["chunk"], routes=routes, every=every,
                                pieces=None if recording is None else recording.pieces)
    loop_s = time.perf_counter() - tic
    if not result.measurements:
        raise UserError(f"no range measurements from {name}: {result.report.summary()}")
    truth, radius = plan["truth"], plan["scoring"]["radius"]
    scores = scene.score_traces(result, truth, radius, start_time=start)
    per_segment = scene.frontend_seconds_per_segment(result)
    scene.add_rtf(scores, result, pipe["hop"])
    payload = _payload(args, plan, fs, frontends, result, per_segment, loop_s, recording)
    written = scene.write_outputs(out_dir, result, scores, payload, sensor_positions(trajectory.poses, mic["offset"]),
                                  truth, radius,
                                  title=f"{Path(name).name}: window {pipe['window']} s, "
                                        f"front-ends {', '.join(frontends)}")
    print(f"{name}: {result.audio_seconds:.1f} s at {fs} Hz")
    if recording is not None and recording.gaps.count:
        from mono_ssl.bags import gap_line

        print(f"mono-ssl localize: warning: {gap_line(recording, pipe['window'], pipe['hop'])}", file=sys.stderr)
    for label, report in result.reports.items():
        print(f"front-end {label!r}: {report.summary()}")
    print(scene.results_table(scores, radius, with_truth=truth is not None))
    print(f"localisation {loop_s:.1f} s; {scene.wrote_line(written)}")
    if args.write_bag is not None:
        _write_bag(args, result, recording)
    return 0


def _parse_config(args: argparse.Namespace) -> dict[str, Any]:
    """The localize config's sections, checked (every key) and with defaults; builds nothing."""
    from mono_ssl import scene
    from mono_ssl.config import load_config, parse_params, section
    from mono_ssl.paths import find_config

    path = find_config(args.config)
    config = load_config(path)
    owner = str(path)
    scene.check_keys(config, LOCALIZE_KEYS, owner)
    declared = _params()
    truth = scene.vector_key(config, "truth", 2, None, owner) if config.get("truth") is not None else None
    plan = {
        "path": path, "truth": truth,
        "audio": parse_params(declared["audio"], section(config, "audio", owner, required=False) or {},
                              owner="section 'audio'", ignore=()),
        "poses": parse_params(declared["poses"], section(config, "poses", owner, required=False) or {},
                              owner="section 'poses'", ignore=()),
        "microphone": scene.parse_section(config, "microphone", owner, required=False),
        "pipeline": scene.parse_section(config, "pipeline", owner, required=False),
        "scoring": scene.parse_section(config, "scoring", owner, required=False),
        "frontends": scene.frontend_configs(config, owner, truth=truth),
    }
    plan["backends"], plan["routes"] = scene.split_routes(scene.backend_configs(config, owner), list(plan["frontends"]))
    scene.frontend_every(plan["frontends"])  # a bad 'every' fails before the recording is read
    return plan


def _read_recording(args: argparse.Namespace, plan: dict[str, Any]) -> tuple[Any, int, Any, float, str, Any]:
    """``(audio, fs, trajectory, start time, name, bag recording or None)`` from the WAV + poses or the bag."""
    from mono_ssl.errors import UserError
    from mono_ssl.io import read_poses, read_wav

    window, channel = plan["pipeline"]["window"], plan["audio"]["channel"]
    if args.bag is not None:
        from mono_ssl import bags

        recording = bags.read_bag(args.bag, audio_topic=args.audio_topic or AUDIO_TOPIC,
                                  pose_topic=args.pose_topic or POSE_TOPIC, channel=channel,
                                  info_topic=args.audio_info_topic, tf_frames=args.tf_frames)
        bags.check_coverage(recording, window)
        return recording.audio, recording.fs, recording.trajectory, recording.start_time, str(args.bag), recording
    audio, fs = read_wav(args.audio, channel=channel)
    trajectory = read_poses(args.poses, format=plan["poses"]["format"])
    start = plan["audio"]["start_time"]
    end = start + len(audio) / fs
    if trajectory.times[-1] < start + window / 2 or trajectory.times[0] > end - window / 2:
        raise UserError(f"the poses ({trajectory.times[0]:.3f}..{trajectory.times[-1]:.3f} s) do not overlap "
                        f"the audio ({start:.3f}..{end:.3f} s); set audio.start_time to the first sample's "
                        f"time on the poses' clock")
    return audio, fs, trajectory, start, str(args.audio), None


def _payload(args: argparse.Namespace, plan: dict[str, Any], fs: int, frontends: dict[str, Any], result: Any,
             per_segment: dict[str, float], loop_s: float, recording: Any) -> dict[str, Any]:
    """results.json of a localize run, less the backends' scores."""
    from mono_ssl import scene

    pipe, truth = plan["pipeline"], plan["truth"]
    if recording is None:
        inputs: dict[str, Any] = {"audio": str(args.audio), "poses": str(args.poses)}
    else:
        from mono_ssl.bags import summary

        inputs = {"audio": recording.audio_topic, "poses": recording.pose_topic,
                  "bag": summary(recording, pipe["window"], pipe["hop"])}
    return {
        "command": "localize", "config": str(plan["path"]), **inputs,
        "fs": fs, "channel": plan["audio"]["channel"], "truth": None if truth is None else {"source": list(truth)},
        **scene.frontend_payload(plan["frontends"], frontends, result), "pipeline": pipe,
        "unposed_segments": len(result.report.unposed_times),
        "timing": {"localisation_s": loop_s, "audio_s": result.audio_seconds,
                   "frontend_ms_per_segment": {k: 1e3 * v for k, v in per_segment.items()}},
    }


def _write_bag(args: argparse.Namespace, result: Any, recording: Any) -> None:
    from mono_ssl.bags import write_estimates_bag

    topic = args.estimate_topic or ESTIMATE_TOPIC
    estimates = {label: trace.arrays() for label, trace in result.traces.items()}
    write_estimates_bag(args.write_bag, estimates, topic, recording.frame_id, bag_time=recording.bag_time,
                        storage="sqlite3" if recording.storage == "ROS 2 sqlite3" else "mcap")
    print(f"wrote {args.write_bag}: one point per update on {topic}/BACKEND")
