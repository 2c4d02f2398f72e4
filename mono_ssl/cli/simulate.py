"""``mono-ssl simulate``: write simulated data, either distance-estimation samples of a data set or a
moving-robot recording with its poses.

- ``--config sim1 --out DIR``: ``DIR/<split>_<index>.wav`` (32-bit float), ``DIR/labels.csv`` (one row per
  sample: file, horizontal distance in metres and the geometry behind it) and ``DIR/metadata.json`` (the
  data-set spec, split and sample count).
- ``--recording OUT.wav --poses OUT.csv [--config demo]``: the scene of a demo config (room, source,
  trajectory, audio) as a WAV file and a ``time,x,y,theta`` poses CSV on the audio's clock (the first
  sample is at time 0), the input that ``mono-ssl localize`` takes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

MODES = {"faithful": False, "calibrated": True, "mix": "mix"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, metavar="FILE",
                        help="data-set config: a YAML path or a shipped name (sim1..sim4); with --recording, a "
                             "demo config (default: demo)")
    parser.add_argument("--out", default=None, metavar="DIR", help="output directory of the data set (created if "
                        "missing)")
    parser.add_argument("--limit", type=int, default=None, help="write only the first N samples of the split")
    parser.add_argument("--split", choices=("train", "val", "test"), default="test", help="which split (default: test)")
    parser.add_argument("--mode", choices=tuple(MODES), default=None,
                        help="RIR mode override: faithful FRAM-RIR, calibrated T60, or a per-sample mix "
                             "(default: the config's calibrate_t60)")
    rec = parser.add_argument_group("a moving-robot recording, the input of mono-ssl localize")
    rec.add_argument("--recording", default=None, metavar="OUT.wav", help="write the scene's audio here")
    rec.add_argument("--poses", default=None, metavar="OUT.csv", help="write the robot's poses here (time,x,y,theta)")


def run(args: argparse.Namespace) -> int:
    from mono_ssl.errors import UserError

    if args.recording is not None or args.poses is not None:
        given = [flag for flag, value in (("--out", args.out), ("--limit", args.limit), ("--mode", args.mode))
                 if value is not None] + (["--split"] if args.split != "test" else [])
        if given:
            raise UserError(f"{', '.join(given)} belong to data sets, not to --recording/--poses")
        if args.recording is None or args.poses is None:
            raise UserError("a recording needs both --recording OUT.wav and --poses OUT.csv")
        return write_recording(args.config or "demo", args.recording, args.poses)
    if args.config is None or args.out is None:
        raise UserError("give --config and --out for a data set, or --recording and --poses for a recording")
    return write_dataset(args)


def _writable_file(path: str, flag: str) -> Path:
    from mono_ssl.errors import UserError

    out = Path(path)
    if out.is_dir():
        raise UserError(f"{flag} {out}: is a directory, not a file")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{flag} {out}: cannot create its directory ({exc.strerror})") from None
    return out


def write_recording(config: str, recording: str, poses: str) -> int:
    """Simulate the scene of demo config ``config`` and write its audio and poses."""
    import soundfile as sf

    from mono_ssl import scene
    from mono_ssl.config import load_config
    from mono_ssl.io import write_poses_csv
    from mono_ssl.paths import find_config

    wav_path, poses_path = _writable_file(recording, "--recording"), _writable_file(poses, "--poses")
    path = find_config(config)
    plan = scene.parse_demo(load_config(path), str(path))
    room, truth = plan["room"], plan["source"]["position"]
    print(f"simulating {plan['trajectory'].duration:.1f} s of audio: room {room['dim']} m, T60 {room['rt60']} s, "
          f"source {tuple(truth)} m ...", flush=True)
    rec = scene.simulate_plan(plan)
    sf.write(str(wav_path), rec.audio, rec.fs, subtype="FLOAT")
    write_poses_csv(poses_path, rec.trajectory.times - rec.trajectory.times[0], rec.trajectory.poses)
    print(f"wrote {wav_path} ({len(rec.audio) / rec.fs:.1f} s at {rec.fs} Hz) and {poses_path} "
          f"({len(rec.trajectory.times)} poses); the source is at ({truth[0]:g}, {truth[1]:g}) m")
    print(f"next: mono-ssl localize --audio {wav_path} --poses {poses_path}")
    return 0


def write_dataset(args: argparse.Namespace) -> int:
    """Write the samples of a distance-estimation data set (see the module docstring)."""
    import csv
    import json

    import soundfile as sf
    from tqdm import tqdm

    from mono_ssl._version import __version__
    from mono_ssl.errors import UserError
    from mono_ssl.sim.datasets import DistanceDataset, describe, load_dataset_spec

    if args.limit is not None and args.limit <= 0:
        raise UserError(f"--limit must be a positive number of samples, got {args.limit}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: is a file, not a directory")
    spec = load_dataset_spec(args.config)
    dataset = DistanceDataset(spec, split=args.split, calibrate_t60=None if args.mode is None else MODES[args.mode])
    count = len(dataset) if args.limit is None else min(args.limit, len(dataset))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create the directory ({exc.strerror})") from None

    columns = ["file", "index", "distance_m", "room", "mic", "source", "rt60_s", "room_x", "room_y", "room_z",
               "mic_x", "mic_y", "mic_z", "source_x", "source_y", "source_z", "calibrate_t60", "offset",
               "level_dbfs"]
    width = max(6, len(str(count - 1)))
    with open(out / "labels.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        for i in tqdm(range(count), desc=f"{spec.name} {args.split}", unit="sample"):
            audio, info = dataset.item(i)
            name = f"{args.split}_{i:0{width}d}.wav"
            sf.write(out / name, audio, spec.fs, subtype="FLOAT")
            writer.writerow([name, i, f"{info['distance']:.6f}", info["room"], info["mic"], info["source"],
                             f"{info['rt60']:.6f}", *(f"{v:.6f}" for v in info["room_dim"]),
                             *(f"{v:.6f}" for v in info["mic_xyz"]), *(f"{v:.6f}" for v in info["source_xyz"]),
                             int(info["calibrate_t60"]), info["offset"], f"{info['level_dbfs']:.4f}"])
    metadata = {"mono_ssl_version": __version__, "config": str(args.config), "split": args.split, "count": count,
                "mode": dataset.calibrate_t60, "segment_samples": dataset.segment_samples, "spec": describe(spec)}
    (out / "metadata.json").write_text(json.dumps(metadata, indent=2) + "\n")
    print(f"wrote {count} {args.split} samples of {spec.name} to {out}")
    return 0
