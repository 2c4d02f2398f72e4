"""``mono-ssl evaluate``: distance-estimation metrics of a trained front-end on a simulated split (``--dataset``),
or on measured room impulse responses (``--rirs DIR``).

With ``--rirs`` the folder holds RIR WAVs and a ``metadata.csv`` (``file,distance_m,room``); the periodic chirp is
played through each RIR (:func:`mono_ssl.datasets.real_rirs.play`: folded modulo one period, circularly
convolved with one period, tiled, white noise at ``--snr`` dB), ``--segments`` windows of ``--window`` s are
cut at random offsets, and the ``neural`` (or ``seldnet``) front-end's ranges and sigmas are scored by room
(:func:`mono_ssl.evaluation.grouped_errors`): MAE, median absolute error, mean predicted/true, the fractions
within 1 and 2 stated sigmas, and beside them the MAE of the constant predictor that says the mean distance.

``--frontend CONFIG`` evaluates any range front-end instead of a checkpoint's network (e.g. ``'{type:
ensemble}'``): on ``--rirs`` as above, on ``--dataset`` through its ``estimate_batch`` on the split's segments
(:func:`frontend_on_dataset`), the sigma being the front-end's own.
"""

from __future__ import annotations

import argparse

from frontends.models import NAMED_MODELS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", default=None,
                        help="a checkpoint written by mono-ssl train, or the paper authors' released file")
    parser.add_argument("--model", default=None, help="a model shipped in frontends/models/ instead of --checkpoint: "
                                                      f"{', '.join(NAMED_MODELS)} (shipped the default)")
    parser.add_argument("--frontend", default=None, metavar="CONFIG",
                        help="instead of --checkpoint/--model: a front-end config, inline YAML (e.g. "
                             "'{type: ensemble}') or a YAML file")
    parser.add_argument("--dataset", default=None, help="simulated data set name (sim1..sim4, or synthetic)")
    parser.add_argument("--rirs", default=None, metavar="DIR",
                        help="instead of --dataset: a folder of measured RIR WAVs with metadata.csv "
                             "(file,distance_m,room)")
    parser.add_argument("--split", default="test", choices=("train", "val", "test"), help="split (default test)")
    parser.add_argument("--limit", type=int, default=None, help="evaluate only the first N segments")
    parser.add_argument("--calibrate-t60", default="config", choices=("config", "false", "true", "mix"),
                        help="RIR mode of the evaluation data (default: the training config's; with --frontend, mix)")
    parser.add_argument("--segments", type=int, default=20, help="--rirs: segments per RIR (default 20)")
    parser.add_argument("--window", type=float, default=0.2, help="--rirs: segment length, s (default 0.2)")
    parser.add_argument("--seconds", type=float, default=3.0,
                        help="--rirs: audio played per RIR, s, the segments cut from it (default 3)")
    parser.add_argument("--snr", type=float, default=30.0, help="--rirs: white-noise SNR, dB (default 30)")
    parser.add_argument("--source-wav", default=None,
                        help="--rirs: a WAV of the periodic source, its first 0.1 s used as one period "
                             "(default: the project's chirp)")
    parser.add_argument("--seed", type=int, default=0, help="--rirs: seed of the noise and segment offsets")
    parser.add_argument("--out", default=None, help="directory for metrics.json (and error_distribution.png)")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    parser.add_argument("--num-workers", type=int, default=0, help="DataLoader workers (default 0)")
    parser.add_argument("--quiet", action="store_true", help="--rirs: no progress bar")


def _checkpoint_path(args: argparse.Namespace) -> str:
    """The checkpoint to evaluate: ``--checkpoint``, else the file of the named ``--model`` (default shipped)."""
    from frontends.models import NAMED_MODELS, model_path
    from mono_ssl.errors import UserError

    if args.checkpoint is not None and args.model is not None:
        raise UserError("give --checkpoint or --model, not both")
    if args.checkpoint is not None:
        return args.checkpoint
    if args.model is not None and args.model not in NAMED_MODELS:
        raise UserError(f"--model must be one of {', '.join(NAMED_MODELS)}; got {args.model!r}")
    return str(model_path(args.model or "shipped"))


def frontend_config(text: str) -> dict:
    """``--frontend``: a YAML file's contents when ``text`` names one, else ``text`` parsed as inline YAML."""
    from pathlib import Path

    from mono_ssl.config import load_config, parse_config_text

    path = Path(text)
    if text.endswith((".yaml", ".yml")) or path.is_file():
        return load_config(path)
    return parse_config_text(text, source="--frontend")


def run(args: argparse.Namespace) -> int:
    from frontends.ensemble import PSEUDORANGE_TYPES
    from mono_ssl.errors import UserError

    if (args.dataset is None) == (args.rirs is None):
        raise UserError("give --dataset (a simulated split) or --rirs DIR (measured RIRs), one of them")
    if args.frontend is not None:
        if args.checkpoint is not None or args.model is not None:
            raise UserError("give --frontend or --checkpoint/--model, not both")
        config = frontend_config(args.frontend)
        if config.get("type") in PSEUDORANGE_TYPES:
            raise UserError(f"--frontend: the {config.get('type')!r} front-end gives pseudo-ranges (distance plus an "
                            f"unknown clock offset), which evaluate cannot score against distances")
        return _run_rirs(args, None, config) if args.rirs is not None else _run_frontend_dataset(args, config)
    checkpoint = _checkpoint_path(args)
    return _run_rirs(args, checkpoint) if args.rirs is not None else _run_dataset(args, checkpoint)


def frontend_on_dataset(frontend: object, dataset: object, batch: int = 64, progress: bool = True
                        ) -> tuple[object, object, object, int]:
    """``(pred, sigma, truth, skipped)`` of ``frontend.estimate_batch`` over every item ``(audio, distance)``
    of ``dataset`` (16 kHz), ``batch`` segments at a time; a segment that gives no range is skipped."""
    import numpy as np
    from tqdm import tqdm

    pred, sigma, truth = [], [], []
    skipped = 0
    n = len(dataset)  # type: ignore[arg-type]
    with tqdm(total=n, desc="segments", unit="seg", disable=not progress) as bar:
        for start in range(0, n, batch):
            items = [dataset[i] for i in range(start, min(start + batch, n))]  # type: ignore[index]
            audio = [np.asarray(a, dtype=np.float32).reshape(-1) for a, _ in items]
            for est, (_, d) in zip(frontend.estimate_batch(audio, 16000), items, strict=True):  # type: ignore[attr-defined]
                if est is None:
                    skipped += 1
                    continue
                pred.append(est.range)
                sigma.append(est.sigma)
                truth.append(float(np.asarray(d).reshape(-1)[0]))
            bar.update(len(items))
    return np.array(pred), np.array(sigma), np.array(truth), skipped


def _report_dataset(args: argparse.Namespace, metrics: object, title: str, what: dict, note: str = "") -> None:
    """Print ``metrics`` under ``title`` (then ``note``), and with ``--out`` write metrics.json (``what`` first)
    and the error distribution plot."""
    from pathlib import Path

    from mono_ssl.evaluation import format_metrics, plot_error_distribution
    from mono_ssl.training import write_json

    print(format_metrics(metrics, title))  # type: ignore[arg-type]
    if note:
        print(note)
    if args.out:
        out = Path(args.out)
        write_json(out / "metrics.json", {**what, "dataset": args.dataset, "split": args.split, "limit": args.limit,
                                          **metrics.summary()})  # type: ignore[attr-defined]
        png = plot_error_distribution(metrics, out / "error_distribution.png", f"{args.dataset} {args.split}")  # type: ignore[arg-type]
        print(f"wrote {out / 'metrics.json'} and {png}")


def _run_frontend_dataset(args: argparse.Namespace, config: dict) -> int:
    from mono_ssl.errors import UserError
    from mono_ssl.evaluation import distance_metrics
    from mono_ssl.registry import build_frontend
    from mono_ssl.training import make_dataset

    if args.limit is not None and args.limit <= 0:
        raise UserError(f"--limit must be > 0, got {args.limit}")
    frontend = build_frontend(config)
    mode = {"config": "mix", "false": False, "true": True, "mix": "mix"}[args.calibrate_t60]
    data = make_dataset(args.dataset, args.split, args.window, args.limit, mode, 0)
    if args.limit is not None and len(data) > args.limit:
        from torch.utils.data import Subset

        data = Subset(data, range(args.limit))
    pred, sigma, truth, skipped = frontend_on_dataset(frontend, data, progress=not args.quiet)
    if pred.size == 0:
        raise UserError(f"the front-end returned no range for any segment of split {args.split!r} of {args.dataset!r}")
    note = f"({skipped} segments gave no range and are left out)" if skipped else ""
    _report_dataset(args, distance_metrics(pred, truth, sigma), f"{config.get('type')} front-end on {args.dataset} "
                    f"{args.split}", {"frontend": dict(config), "skipped": skipped}, note)
    return 0


def _run_dataset(args: argparse.Namespace, checkpoint: str) -> int:
    from pathlib import Path

    from mono_ssl.errors import UserError
    from mono_ssl.evaluation import SigmaCalibration, distance_metrics
    from mono_ssl.training import evaluate_network, network_from_checkpoint, read_checkpoint, resolve_device

    if args.limit is not None and args.limit <= 0:
        raise UserError(f"--limit must be > 0, got {args.limit}")
    if args.num_workers < 0:
        raise UserError(f"--num-workers must be >= 0, got {args.num_workers}")
    device = resolve_device(args.device)
    ckpt = read_checkpoint(checkpoint)
    cfg = dict(ckpt.get("train_config") or {})
    model = network_from_checkpoint(ckpt).to(device)
    mode = {"config": "config", "false": False, "true": True, "mix": "mix"}[args.calibrate_t60]
    pred, truth = evaluate_network(model, cfg, args.dataset, args.split, args.limit, device, args.num_workers, mode)
    if pred.size == 0:
        raise UserError(f"split {args.split!r} of {args.dataset!r} has no segments")
    calib = ckpt.get("sigma_calibration")
    sigma = SigmaCalibration.from_dict(calib).sigma(pred) if calib else None
    note = "(the checkpoint has no sigma calibration: no coverage figures)" if sigma is None else ""
    _report_dataset(args, distance_metrics(pred, truth, sigma), f"{Path(checkpoint).name} on {args.dataset} "
                    f"{args.split}", {"checkpoint": str(checkpoint)}, note)
    return 0


def _run_rirs(args: argparse.Namespace, checkpoint: str | None, config: dict | None = None) -> int:
    """``--rirs`` with the network of ``checkpoint``, or (None) the front-end ``config`` of ``--frontend``."""
    import math
    from dataclasses import asdict
    from pathlib import Path

    from mono_ssl.datasets.real_rirs import load_rir_set, predict_rirs, source_period
    from mono_ssl.errors import UserError
    from mono_ssl.evaluation import format_grouped_errors, grouped_errors
    from mono_ssl.registry import build_frontend
    from mono_ssl.training import read_checkpoint, write_json

    for name, value in (("--segments", args.segments), ("--window", args.window), ("--seconds", args.seconds)):
        if not (math.isfinite(value) and value > 0):
            raise UserError(f"{name} must be > 0, got {value}")
    if not math.isfinite(args.snr):
        raise UserError(f"--snr must be a finite number of dB, got {args.snr}")
    rirs = load_rir_set(args.rirs)
    period = source_period(args.source_wav)
    if checkpoint is None:  # --frontend
        assert config is not None
        frontend = build_frontend(config)
        name = f"the {config.get('type')} front-end"
    else:
        kind = {"FilterAttentionNet": "neural", "SeldNet": "seldnet"}[read_checkpoint(checkpoint)["model_class"]]
        device = "cpu" if args.device == "auto" else args.device
        frontend = build_frontend({"type": kind, "checkpoint": checkpoint, "device": device})
        name = Path(checkpoint).name
    result = predict_rirs(frontend, rirs, segments=args.segments, window=args.window, seconds=args.seconds,
                          snr_db=args.snr, seed=args.seed, one_period=period, progress=not args.quiet)
    if result.pred.size == 0:
        raise UserError(f"the front-end returned no range for any segment of {args.rirs}")
    rows = grouped_errors(result.pred, result.truth, result.sigma, result.room)
    source = Path(args.source_wav).name if args.source_wav else "the project's chirp"
    title = (f"{name} on {len(rirs)} measured RIRs in {args.rirs} ({source}, {args.snr:g} dB SNR, "
             f"{args.segments} segments of {args.window:g} s per RIR)")
    print(format_grouped_errors(rows, title))
    if not getattr(frontend, "sigma_calibrated", True):
        print(f"(the checkpoint has no sigma calibration: the coverage is of the constant fallback sigma "
              f"{frontend.fallback_sigma:g} m)")
    if result.skipped:
        print(f"({result.skipped} segments gave no range and are left out)")
    if args.out:
        out = Path(args.out)
        what = {"frontend": dict(config or {})} if checkpoint is None else {"checkpoint": str(checkpoint)}
        write_json(out / "metrics.json", {**what, "rirs": str(args.rirs), "source": source,
                                          "snr_db": args.snr, "segments_per_rir": args.segments,
                                          "window_s": args.window, "seed": args.seed, "skipped": result.skipped,
                                          "rooms": [asdict(r) for r in rows]})
        print(f"wrote {out / 'metrics.json'}")
    return 0
