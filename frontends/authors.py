"""The paper authors' released checkpoint format, read into the project's :class:`FilterAttentionNet`.

Their file (``torch.save`` of ``{"model": state_dict, "optimizer", "epoch", "loss"}``) holds the same
42,911 parameters under their own names. :func:`convert_state_dict` renames them and changes the two
places where the layouts differ:

* **input channels**: their subband stacking puts feature k (Re, Im, sin, cos) of subband n in channel
  ``4 n + k``, the project's in ``k N + n`` (N = 16 subbands); the input 1x1 conv's columns are permuted
  so that ``W_project[:, k N + n] = W_authors[:, 4 n + k]``;
* **attention heads**: they keep one 1x1 conv, one PReLU slope and one norm per head (``Queries.h``,
  ``Keys.h``, ``Values.h``); the project holds each of Q, K, V as one conv whose output channels are the
  heads in order (channel ``h * c + i``), one slope per head and per-channel gains: their heads' weights,
  biases, slopes and gains are concatenated in head order (the order their code concatenates the heads'
  outputs in, so the projection's input channels need no permutation).

Everything else maps one to one (the Filter Process's grouped fusion reads channel ``3 c + i`` in both,
the GRU sees the 16 bins of the output conv per frame in both). Their network normalises the attention's
Q, K, V and projection over channels at every (frequency, frame) bin, and their input front adds a reflect
padding: the converted model is built with ``attention_norm="bin"`` and ``front="authors"``
(:mod:`frontends.filter_attention`, :func:`frontends.features.front_signal`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor

from mono_ssl.errors import UserError

#: The model arguments their network needs (the paper's sizes are the defaults of every other argument).
AUTHORS_MODEL_ARGS = {"front": "authors", "attention_norm": "bin"}
#: A state-dict key that only their format has (how a file is recognised as theirs).
_MARKER = "blocks.0.convs.conv1.0.weight"
_ONE_TO_ONE_TOP = {"conv1.bias": "input_conv.bias", "PReLU.weight": "input_act.weight",
                   "conv_out.weight": "output_conv.weight", "conv_out.bias": "output_conv.bias",
                   "linear_out.weight": "regressor.weight", "linear_out.bias": "regressor.bias"}
_BN_FIELDS = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")
_GRU_FIELDS = ("weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0")
# Their Filter Process module -> the project's (Sequential indices 0 conv, 1 BN, 2 PReLU).
_FILTER = {"conv1.0": "pointwise", "conv1.1": "pointwise_bn", "conv1.2": "pointwise_act",
           "conv2.0": "fusion", "conv2.1": "fusion_bn", "conv2.2": "fusion_act"}
_FIELDS = {"": ("weight", "bias"), "_bn": _BN_FIELDS, "_act": ("weight",)}
_HEADS = {"Queries": "query", "Keys": "key", "Values": "value"}


def is_authors_checkpoint(ckpt: Any) -> bool:
    """Whether a loaded object looks like the authors' release: a dict whose ``model`` is their state dict."""
    return isinstance(ckpt, Mapping) and isinstance(ckpt.get("model"), Mapping) and _MARKER in ckpt["model"]


def _count(state: Mapping[str, Any], prefix: str) -> int:
    """How many consecutive ``prefix{i}.`` indices the state dict has."""
    i = 0
    while any(k.startswith(f"{prefix}{i}.") for k in state):
        i += 1
    return i


def convert_state_dict(state: Mapping[str, Tensor], n_subbands: int = 16) -> dict[str, Tensor]:
    """Their state dict -> the project's :class:`FilterAttentionNet` state dict (see the module docstring).

    Every one of their keys is used exactly once; KeyError names a key of theirs that is missing, and
    ValueError lists keys that no rule consumed.
    """
    used: set[str] = set()

    def take(key: str) -> Tensor:
        used.add(key)
        return state[key].detach().clone()

    out: dict[str, Tensor] = {}
    w = take("conv1.weight")
    k_features = w.shape[1] // n_subbands
    # Project column k * N + n is their column n * K + k.
    order = torch.tensor([n * k_features + k for k in range(k_features) for n in range(n_subbands)])
    out["input_conv.weight"] = w[:, order].contiguous()
    for theirs, ours in _ONE_TO_ONE_TOP.items():
        out[ours] = take(theirs)
    for field in _BN_FIELDS:
        out[f"input_bn.{field}"] = take(f"bn.{field}")
    for field in _GRU_FIELDS:
        out[f"gru.{field}"] = take(f"gru.{field}")
    for b in range(_count(state, "blocks.")):
        src = dst = f"blocks.{b}."
        for theirs, ours in _FILTER.items():
            for field in _FIELDS[ours[ours.find("_"):] if "_" in ours else ""]:
                out[f"{dst}filter.{ours}.{field}"] = take(f"{src}convs.{theirs}.{field}")
        for j in range(_count(state, f"{src}convs.filters.")):
            for field in ("weight", "bias"):
                out[f"{dst}filter.branches.{j}.{field}"] = take(f"{src}convs.filters.{j}.{field}")
        for theirs, ours in _HEADS.items():
            heads = range(_count(state, f"{src}att.{theirs}."))
            part = [f"{src}att.{theirs}.{h}." for h in heads]
            out[f"{dst}attention.{ours}.weight"] = torch.cat([take(p + "conv.weight") for p in part])
            out[f"{dst}attention.{ours}.bias"] = torch.cat([take(p + "conv.bias") for p in part])
            out[f"{dst}attention.{ours}_act.weight"] = torch.cat([take(p + "act.weight").reshape(1) for p in part])
            out[f"{dst}attention.{ours}_norm.weight"] = torch.cat([take(p + "norm.gamma").reshape(-1) for p in part])
            out[f"{dst}attention.{ours}_norm.bias"] = torch.cat([take(p + "norm.beta").reshape(-1) for p in part])
        proj = f"{src}att.attn_concat_proj."
        out[f"{dst}attention.project.weight"] = take(proj + "conv.weight")
        out[f"{dst}attention.project.bias"] = take(proj + "conv.bias")
        out[f"{dst}attention.project_act.weight"] = take(proj + "act.weight")
        out[f"{dst}attention.project_norm.weight"] = take(proj + "norm.gamma").reshape(-1)
        out[f"{dst}attention.project_norm.bias"] = take(proj + "norm.beta").reshape(-1)
        out[f"{dst}norm.weight"] = take(f"{src}norm.gamma").reshape(-1)
        out[f"{dst}norm.bias"] = take(f"{src}norm.beta").reshape(-1)
    unused = sorted(set(state) - used)
    if unused:
        raise ValueError(f"{len(unused)} keys have no place in the network: {', '.join(unused[:4])}")
    return out


def from_authors_checkpoint(ckpt: Mapping[str, Any], source: str = "<checkpoint>") -> dict[str, Any]:
    """The entries of a mono-ssl checkpoint (all but ``format`` and ``version``) from their loaded file:
    the model class and arguments, the converted weights, no sigma calibration, and their ``epoch``.

    The optimiser state and the training loss are left out. UserError naming ``source`` when the weights do
    not fit.
    """
    try:
        state = convert_state_dict(ckpt["model"])
    except KeyError as exc:
        raise UserError(f"checkpoint {source} looks like the paper authors' release, but its weights lack "
                        f"{exc.args[0]!r}") from None
    except (ValueError, RuntimeError, IndexError) as exc:
        raise UserError(f"checkpoint {source} looks like the paper authors' release, but its weights do not "
                        f"fit: {exc}") from None
    out: dict[str, Any] = {"model_class": "FilterAttentionNet", "model_args": dict(AUTHORS_MODEL_ARGS),
                           "state_dict": state, "sigma_calibration": None}
    if isinstance(ckpt.get("epoch"), int):
        out["epoch"] = ckpt["epoch"]
    return out
