"""``mono-ssl simulate``: write distance-estimation samples of a data set (WAV files, labels, metadata).

Writes ``DIR/<split>_<index>.wav`` (32-bit float), ``DIR/labels.csv`` (one row per sample: file,
horizontal distance in metres and the geometry behind it) and ``DIR/metadata.json`` (the data-set spec,
split and sample count).
"""

from __future__ import annotations

import argparse

MODES = {"faithful": False, "calibrated": True, "mix": "mix"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="data-set config: a YAML path or a shipped name (sim1..sim4)")
    parser.add_argument("--out", required=True, help="output directory (created if missing)")
    parser.add_argument("--limit", type=int, default=None, help="write only the first N samples of the split")
    parser.add_argument("--split", choices=("train", "val", "test"), default="test", help="which split (default: test)")
    parser.add_argument("--mode", choices=tuple(MODES), default=None,
                        help="RIR mode override: faithful FRAM-RIR, calibrated T60, or a per-sample mix "
                             "(default: the config's calibrate_t60)")


def run(args: argparse.Namespace) -> int:
    import csv
    import json
    from pathlib import Path

    import soundfile as sf
    from tqdm import tqdm

    from mono_ssl import __version__
    from mono_ssl.errors import UserError
    from mono_ssl.sim.datasets import DistanceDataset, describe, load_dataset_spec

    if args.limit is not None and args.limit <= 0:
        raise UserError(f"--limit must be a positive number of samples, got {args.limit}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {str(out)!r} exists and is not a directory")
    spec = load_dataset_spec(args.config)
    dataset = DistanceDataset(spec, split=args.split, calibrate_t60=None if args.mode is None else MODES[args.mode])
    count = len(dataset) if args.limit is None else min(args.limit, len(dataset))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create --out {str(out)!r}: {exc.strerror}") from None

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
