"""The ``mono-ssl`` command line.

Each sub-command lives in its own module exposing ``add_arguments(parser)`` and ``run(args) -> int``;
those modules import only argparse at top level, so ``--help`` answers instantly. A
:class:`~mono_ssl.errors.MonoSSLError` raised by a command is printed as one line, exit code 1. Without
a command, ``mono-ssl`` prints its help (the commands) and exits with code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("mono_ssl.cli.demo", "simulate the paper's experiment and localise the source with every backend"),
    "localize": ("mono_ssl.cli.localize", "localise a source from a real recording and robot poses"),
    "compare": ("mono_ssl.cli.compare", "Monte-Carlo comparison of backends and window lengths"),
    "simulate": ("mono_ssl.cli.simulate", "write a simulated recording + poses, or data-set samples (WAV + labels)"),
    "train": ("mono_ssl.cli.train", "train a neural range front-end"),
    "evaluate": ("mono_ssl.cli.evaluate", "evaluate a front-end on a simulated test split or on measured RIRs"),
    "finetune": ("mono_ssl.cli.finetune", "adapt a neural front-end to a room from recordings at known distances"),
    "model-info": ("mono_ssl.cli.model_info", "print a model's parameter count and MACs"),
    "export": ("mono_ssl.cli.export", "export a front-end model to ONNX or TorchScript"),
    "compare-frontends": ("mono_ssl.cli.compare_frontends", "train and compare the neural and SeldNet front-ends"),
    "example": ("mono_ssl.cli.example", "a short range-only localisation example (no audio)"),
}


#: Longest ``--seconds`` segment that ``model-info`` and ``export`` accept (s).
MAX_SECONDS = 60.0


def check_segment_seconds(seconds: float) -> None:
    """UserError unless ``seconds`` (a command's ``--seconds``) lies between one 512-sample STFT frame at
    16 kHz and :data:`MAX_SECONDS` (NaN and infinity are refused)."""
    from mono_ssl.errors import UserError

    if not 512 <= seconds * 16000 <= MAX_SECONDS * 16000:
        raise UserError(f"--seconds must be from 0.032 s (one 512-sample STFT frame) to {MAX_SECONDS:g} s, "
                        f"got {seconds}")


def _load(name: str):
    module_name = COMMANDS[name][0]
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            return None
        raise


def build_parser() -> argparse.ArgumentParser:
    from mono_ssl._version import __version__

    parser = argparse.ArgumentParser(
        prog="mono-ssl", description="Single-microphone sound-source localisation and range-only estimation.",
        epilog="Run 'mono-ssl COMMAND --help' for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"mono-ssl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        module = _load(name)
        if module is None:
            continue
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    from mono_ssl.errors import MonoSSLError

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args._module.run(args) or 0)
    except MonoSSLError as exc:
        print(f"mono-ssl {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"mono-ssl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
