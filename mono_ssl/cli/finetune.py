"""``mono-ssl finetune``: adapt a neural front-end to a room from recordings at known distances (the paper's
fine-tuning on five known positions of its room).

``--recordings DIR`` holds WAV files of the periodic chirp as heard in the target room, one per position, and a
``metadata.csv`` with the columns ``file,distance_m`` (source-microphone distance, m). The start network
(``--checkpoint``, or ``--model``, default the shipped one) is fine-tuned and its sigma recalibrated as
:mod:`mono_ssl.training.finetune` describes; the result is written to ``--out`` in the project's checkpoint format
(``{"type": "neural", "checkpoint": OUT}``), with an ``adaptation`` entry. Every problem of the input (no folder,
no metadata, a bad row, a missing WAV, fewer than 2 distinct distances) is one line naming it.

Or ``--audio REC.wav --poses POSES.csv --source X Y``: one recording of the robot moving in the room, its poses
(as ``mono-ssl localize`` reads them, the first sample at ``--start-time`` on their clock) and the known source;
``--positions`` pieces of ``--seconds`` evenly spaced along the path are the known-distance recordings.
``--source toa`` finds the source from the same recording first, by the chirp's arrival time
(:func:`mono_ssl.source_fix.locate_source`: refused unless its 2σ radius is within 5 cm), so that a lap teaches
the network its room with nothing measured by hand.
"""

from __future__ import annotations

import argparse

from frontends.models import NAMED_MODELS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--recordings", default=None, metavar="DIR",
                        help="folder of WAV recordings with metadata.csv (file,distance_m)")
    path = parser.add_argument_group("or one recording along a path, with its poses and the known source")
    path.add_argument("--audio", default=None, metavar="REC.wav", help="the recording (channel 0)")
    path.add_argument("--poses", default=None, metavar="POSES.csv", help="robot poses: CSV time,x,y,theta or TUM")
    path.add_argument("--source", nargs="+", default=None, metavar="X Y | toa",
                      help="the source's position in the poses' frame, m; or toa: found from the recording by "
                           "the chirp's arrival time")
    path.add_argument("--start-time", type=float, default=0.0, help="time of the first sample on the poses' clock, s")
    path.add_argument("--positions", type=int, default=5, help="pieces of the path to adapt on (default 5)")
    path.add_argument("--seconds", type=float, default=3.0, help="length of each piece, s (default 3)")
    parser.add_argument("--checkpoint", default=None, help="start checkpoint (a mono-ssl checkpoint or the paper "
                                                           "authors' release)")
    parser.add_argument("--model", default=None, help="a model shipped in frontends/models/ instead of --checkpoint: "
                                                      f"{', '.join(NAMED_MODELS)} (shipped the default)")
    parser.add_argument("--out", required=True, metavar="OUT.pt", help="the adapted checkpoint to write")
    parser.add_argument("--steps", type=int, default=200, help="fine-tuning steps (default 200)")
    parser.add_argument("--lr", type=float, default=1e-4, help="Adam learning rate (default 1e-4)")
    parser.add_argument("--layers", default="all", choices=("all", "head"),
                        help="train every layer (default) or only the output convolution, GRU and regressor")
    parser.add_argument("--sigma", default="cv", choices=("cv", "heldout", "start"),
                        help="sigma calibration: fitted on leave-one-position-out residuals (default; one more "
                             "fine-tuning per position), on the adapted network's own held-out windows, or the "
                             "start network's kept (start: not fitted to the adaptation's own positions)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the window draws (default 0)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from frontends.models import NAMED_MODELS
    from mono_ssl.errors import UserError
    from mono_ssl.training.finetune import FinetuneSettings, finetune, write_finetuned

    if args.checkpoint is not None and args.model is not None:
        raise UserError("give --checkpoint or --model, not both")
    if args.model is not None and args.model not in NAMED_MODELS:
        raise UserError(f"--model must be one of {', '.join(NAMED_MODELS)}; got {args.model!r}")
    start = args.checkpoint if args.checkpoint is not None else (args.model or "shipped")
    recordings = _recordings(args)
    settings = FinetuneSettings(steps=args.steps, lr=args.lr, layers=args.layers, seed=args.seed,
                                sigma=args.sigma)
    result = finetune(start, recordings, settings, progress=not args.quiet)
    path = write_finetuned(result, args.out)
    before, after = result.adaptation["heldout_before"], result.adaptation["heldout_after"]
    cal = result.sigma_calibration
    print(f"fine-tuned {start} on {len(recordings)} recordings at {result.adaptation['positions']} distances: "
          f"held-out MAE {before['heldout_mae']:.3f} m -> {after['heldout_mae']:.3f} m (best step "
          f"{after['step']}); sigma = max({cal['min']:.3f}, {cal['intercept']:.4f} + {cal['slope']:.4f} d) m")
    print(f"wrote {path}")
    return 0


def _recordings(args: argparse.Namespace) -> list:
    """The known-distance recordings: the ``--recordings`` folder, or pieces of ``--audio`` along ``--poses``."""
    from mono_ssl.datasets.real_rirs import load_recording_set, recordings_along_a_path
    from mono_ssl.errors import UserError

    along = [flag for flag, value in (("--audio", args.audio), ("--poses", args.poses), ("--source", args.source))
             if value is not None]
    if args.recordings is not None:
        if along:
            raise UserError(f"give --recordings or --audio/--poses/--source, not both ({', '.join(along)} given)")
        return load_recording_set(args.recordings)
    if len(along) != 3:
        raise UserError("give --recordings DIR, or --audio REC.wav --poses POSES.csv --source X Y")
    if args.positions < 2 or not args.seconds > 0:
        raise UserError(f"--positions must be >= 2 and --seconds > 0; got {args.positions} and {args.seconds}")
    from pathlib import Path

    from mono_ssl.io import read_poses, read_wav

    source = None if args.source == ["toa"] else _source_xy(args.source)
    audio, fs = read_wav(args.audio)
    trajectory = read_poses(args.poses)
    if source is None:
        from mono_ssl.source_fix import locate_source

        fix = locate_source(audio, fs, trajectory.times, trajectory.poses, start_time=args.start_time)
        source = fix.position
        print(f"source located by the chirp's arrival time at ({source[0]:.3f}, {source[1]:.3f}) m, 2-sigma "
              f"{fix.radius_2sigma:.3f} m, from {fix.measurements} pseudo-ranges (loudspeaker clock "
              f"{fix.source_clock_ppm:+.1f} ppm)")
    return recordings_along_a_path(audio, fs, trajectory.times, trajectory.poses, source,
                                   positions=args.positions, seconds=args.seconds, start_time=args.start_time,
                                   name=Path(args.audio).name)


def _source_xy(values: list[str]) -> tuple[float, float]:
    """``--source X Y`` as two finite floats (m); UserError otherwise."""
    import math

    from mono_ssl.errors import UserError

    try:
        xy = tuple(float(v) for v in values)
    except ValueError:
        xy = ()
    if len(xy) != 2 or not all(math.isfinite(v) for v in xy):
        raise UserError(f"--source takes X Y (two numbers, m) or toa; got {' '.join(values)!r}")
    return xy  # type: ignore[return-value]
