"""``mono-ssl model-info``: a front-end network's trainable parameters and multiply-accumulates.

MACs are counted with ``torch.utils.flop_counter.FlopCounterMode`` on one segment (MACs = FLOPs / 2)
running the literal operations of the paper (three depth-wise branches, per-head attention); the
folded inference network's count is printed beside it. On CPU the GRU decomposes into matrix
products the counter sees, so it is included; the line "GRU" says whether the counted matrix
products match the GRU's analytic count. Normalisations, activations and the STFT are not counted
(they are not multiply-accumulates of weights), as in the paper's figures. The paper's figures are
printed beside the counts only for the paper's network at the paper's size (every constructor argument
at its default); a network of another size is described by the arguments that differ. A checkpoint's
epoch and stored metrics follow as aligned ``key  value`` lines, nested mappings as indented sections
and lists of per-bin figures as tables.
"""

from __future__ import annotations

import argparse
import textwrap
from collections.abc import Mapping
from typing import Any

PAPER = {"FilterAttentionNet": {"params": 43_000, "macs": 17.4e6}, "SeldNet": {"params": 649_000, "macs": 93.6e6}}
MODEL_NAMES = {"filter_attention": "FilterAttentionNet", "seldnet": "SeldNet"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", choices=sorted(MODEL_NAMES), default="filter_attention",
                        help="network with default arguments (ignored with --checkpoint)")
    parser.add_argument("--checkpoint", metavar="PATH", help="a mono-ssl checkpoint: count its model")
    parser.add_argument("--seconds", type=float, default=0.2, help="segment length for the MAC count (s)")


def count_macs(model: Any, samples: int) -> dict[str, float]:
    """MACs of one forward pass over ``samples`` samples, total and per aten op (FlopCounterMode / 2)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    audio = torch.randn(1, samples, generator=torch.Generator().manual_seed(0))
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(audio)
    per_op = {str(k).removeprefix("aten."): v / 2 for k, v in counter.get_flop_counts()["Global"].items()}
    return {"total": counter.get_total_flops() / 2, **per_op}


def gru_macs(gru: Any, frames: int) -> int:
    """Analytic multiply-accumulates of an ``nn.GRU`` over ``frames`` steps for one sequence."""
    total = 0
    directions = 2 if gru.bidirectional else 1
    for layer in range(gru.num_layers):
        inputs = gru.input_size if layer == 0 else gru.hidden_size * directions
        total += directions * frames * 3 * gru.hidden_size * (inputs + gru.hidden_size)
    return total


def model_report(model: Any, seconds: float) -> dict[str, Any]:
    """Parameters and MACs of ``model`` for a ``seconds``-long 16 kHz segment, as a plain dict."""
    from frontends.filter_attention import FilterAttentionNet, count_parameters

    name = type(model).__name__
    samples = int(round(seconds * 16000))
    frames = 1 + samples // model.hop
    model = model.eval()
    report: dict[str, Any] = {"model": name, "params": count_parameters(model), "seconds": seconds,
                              "samples": samples, "frames": frames}
    if isinstance(model, FilterAttentionNet):
        model.literal = True
        report["macs"] = count_macs(model, samples)
        model.literal = False
        from frontends.fused import fuse

        report["fused_macs"] = count_macs(fuse(model), samples)["total"]
    else:
        report["macs"] = count_macs(model, samples)
    matrix = report["macs"].get("mm", 0.0) + report["macs"].get("addmm", 0.0)
    report["gru_macs"] = gru_macs(model.gru, frames)
    report["gru_counted"] = bool(matrix >= report["gru_macs"])
    report["paper"] = paper_figures(model)
    report["size_changes"] = size_changes(model)
    return report


def size_changes(model: Any) -> dict[str, tuple[Any, Any]]:
    """The constructor arguments of ``model`` that differ from its class's defaults (the paper's network at
    the paper's size): ``{name: (value, default)}``, empty for the paper's network."""
    default = type(model)().init_args
    return {key: (value, default.get(key)) for key, value in model.init_args.items() if value != default.get(key)}


def paper_figures(model: Any) -> dict[str, float] | None:
    """The paper's parameter and MAC figures for ``model``, or None unless it is one of the paper's networks
    (:data:`PAPER`) with every constructor argument at the paper's value."""
    figures = PAPER.get(type(model).__name__)
    return figures if figures is not None and not size_changes(model) else None


def format_section(entries: Mapping[str, Any], indent: int = 0) -> list[str]:
    """``entries`` as lines of ``key  value`` with the values of one level in one column; a mapping value
    is a section (its key, then its entries indented by two), a list of mappings a table (a header of their
    keys, then one row each). Floats have four significant digits."""
    pad = " " * indent
    width = max(17 - indent, *(len(str(k)) + 2 for k in entries))
    lines: list[str] = []
    for key, value in entries.items():
        if isinstance(value, Mapping) and value:
            lines.append(f"{pad}{key}")
            lines.extend(format_section(value, indent + 2))
        elif _is_table(value):
            lines.append(f"{pad}{key}")
            lines.extend(_format_table(value, indent + 2))
        else:
            lines.append(f"{pad}{str(key):<{width}}{_scalar(value)}".rstrip())
    return lines


def _is_table(value: Any) -> bool:
    return (isinstance(value, list) and bool(value) and all(isinstance(row, Mapping) for row in value)
            and all(list(row) == list(value[0]) for row in value))


def _format_table(rows: list[Mapping[str, Any]], indent: int) -> list[str]:
    cells = [list(rows[0])] + [[_scalar(v) for v in row.values()] for row in rows]
    widths = [max(len(str(row[i])) for row in cells) for i in range(len(cells[0]))]
    return [" " * indent + "  ".join(f"{str(c):>{w}}" for c, w in zip(row, widths)) for row in cells]


def _scalar(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def run(args: argparse.Namespace) -> int:
    from mono_ssl.cli import check_segment_seconds

    check_segment_seconds(args.seconds)
    from frontends.checkpoint import MODEL_CLASSES, build_model, load_checkpoint

    ckpt = None
    if args.checkpoint:
        ckpt = load_checkpoint(args.checkpoint)
        model = build_model(ckpt, args.checkpoint)
    else:
        model = MODEL_CLASSES[MODEL_NAMES[args.model]]()
    rep = model_report(model, args.seconds)
    macs = rep["macs"]
    print(f"model            {rep['model']}" + (f"  (checkpoint {args.checkpoint})" if ckpt else ""))
    paper = rep["paper"] or {}
    if rep["size_changes"]:
        changes = ", ".join(f"{key} {value} (paper: {default})"
                            for key, (value, default) in rep["size_changes"].items())
        reference = PAPER.get(rep["model"])
        what = f"the paper's {reference['params'] / 1e3:.0f}k-parameter network" if reference else "the paper's size"
        print(f"size             not {what}, so not compared with the paper:")
        print(textwrap.fill(changes, 120, initial_indent=" " * 17, subsequent_indent=" " * 17))
    if paper:
        print(f"parameters       {rep['params']:,} trainable  (paper: {paper['params'] / 1e3:.0f}k, "
              f"{(rep['params'] / paper['params'] - 1):+.1%})")
    else:
        print(f"parameters       {rep['params']:,} trainable")
    line = f"MACs             {macs['total'] / 1e6:.2f} M for {rep['seconds']:g} s ({rep['frames']} frames)"
    if paper:
        line += f"  (paper: {paper['macs'] / 1e6:.1f} M)"
    print(line)
    parts = ", ".join(f"{op} {v / 1e6:.2f} M" for op, v in macs.items() if op != "total")
    print(f"  by op          {parts}")
    print(f"  GRU            {rep['gru_macs'] / 1e6:.3f} M analytic, "
          + ("included in the count (CPU GRU runs as matrix products)" if rep["gru_counted"]
             else "NOT seen by the counter: add it to the total"))
    if "fused_macs" in rep:
        print(f"  folded         {rep['fused_macs'] / 1e6:.2f} M (inference network, frontends.fused)")
    if ckpt is not None:
        cal = ckpt.get("sigma_calibration")
        print("sigma            " + (f"max({cal['min']:g}, {cal['intercept']:g} + {cal['slope']:g} * range) m"
                                     if cal else "no calibration (front-ends use a constant fallback)"))
        shown = {key: ckpt[key] for key in ("epoch", "metrics") if ckpt.get(key) is not None}
        if shown:
            print("\n".join(format_section(shown)))
    return 0
