"""``mono-ssl demo``: simulate the paper's real-world experiment and localise the source with every backend.

The default config (``configs/demo.yaml``) is the paper's setting (Section V): a 5.9 x 6.9 x 2.9 m room
with T60 0.6 s, the robot on a 1 m-radius circle from the origin, the source at Location A (2, 2.5) m in
the global frame playing the 0.1 s chirp; the shipped neural front-end turns each 0.2 s segment into a
range online and every backend fuses the same ranges side by side. Prints a table, writes
``results.json``, ``estimates.csv``, ``trajectory.png`` and ``error_vs_time.png``.

The scene itself (its sections, simulation, scoring and outputs) is :mod:`mono_ssl.scene`; this
module parses the arguments, calls it and prints. Only argparse is imported at module level.
"""

from __future__ import annotations

import argparse

DEFAULT_CONFIG = "demo"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=DEFAULT_CONFIG, metavar="FILE",
                        help="demo config: a YAML file or a shipped config name (default: demo)")
    parser.add_argument("--out", default="out/demo", metavar="DIR", help="output directory (default: out/demo)")
    parser.add_argument("--backend", action="extend", nargs="+", metavar="NAME", dest="backends",
                        help="run only these backends of the config (labels under 'backends:')")
    parser.add_argument("--threads", type=int, default=1, metavar="N",
                        help="torch threads for the front-end (default 1: per-segment work is too small to share)")


def run(args: argparse.Namespace) -> int:
    import time

    from mono_ssl import scene
    from mono_ssl.config import load_config
    from mono_ssl.geometry import sensor_positions
    from mono_ssl.paths import find_config, prepare_output_dir
    from mono_ssl.pipeline import localize_recording

    tic = time.perf_counter()
    out_dir = prepare_output_dir(args.out)
    path = find_config(args.config)
    plan = scene.parse_demo(load_config(path), str(path))
    backend_cfgs = scene.select_backends(plan["backends"], args.backends)
    routes = {name: labels for name, labels in plan["routes"].items() if name in backend_cfgs}
    scene.check_threads(args.threads)
    used = scene.used_frontends(plan["frontends"], backend_cfgs, routes)
    frontends, every = scene.build_frontends(used), scene.frontend_every(used)
    scene.limit_threads(args.threads)
    backends = scene.build_backends(backend_cfgs)
    setup_s = time.perf_counter() - tic

    room, truth, pipe, radius = plan["room"], plan["source"]["position"], plan["pipeline"], plan["scoring"]["radius"]
    print(f"simulating {plan['trajectory'].duration:.1f} s of audio: room {room['dim']} m, T60 {room['rt60']} s, "
          f"source {tuple(truth)} m ...", flush=True)
    tic = time.perf_counter()
    recording = scene.simulate_plan(plan)
    sim_s = time.perf_counter() - tic

    tic = time.perf_counter()
    t0 = float(recording.trajectory.times[0])
    result = localize_recording(frontends, backends, recording.audio, recording.fs, recording.trajectory.times,
                                recording.trajectory.poses, window=pipe["window"], hop=pipe["hop"],
                                sensor_offset=plan["microphone"]["offset"], chunk_seconds=pipe["chunk"],
                                start_time=t0, routes=routes, every=every)
    loop_s = time.perf_counter() - tic

    scores = scene.score_traces(result, truth, radius, start_time=t0)
    per_segment = scene.frontend_seconds_per_segment(result)
    scene.add_rtf(scores, result, pipe["hop"])
    payload = scene.demo_payload(plan, path, frontends, result, per_segment,
                                 {"setup_s": setup_s, "simulation_s": sim_s, "localisation_s": loop_s})
    robot_xy = sensor_positions(recording.trajectory.poses, plan["microphone"]["offset"])
    written = scene.write_outputs(out_dir, result, scores, payload, robot_xy, truth, radius,
                                  title=f"demo: T60 {room['rt60']} s, window {pipe['window']} s, "
                                        f"front-ends {', '.join(frontends)}")
    print(scene.stream_summary(result, per_segment))
    print(scene.results_table(scores, radius))
    for name, row in scores.items():
        if row["failures"]:
            print(f"note: {name} raised on {row['failures']} measurements (skipped); last: {row['last_error']}")
    print(f"simulation {sim_s:.1f} s, localisation {loop_s:.1f} s for {result.audio_seconds:.1f} s of audio; "
          f"{scene.wrote_line(written)}")
    return 0
