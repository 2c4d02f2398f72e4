"""Inference-time folding of a trained :class:`FilterAttentionNet` into fewer, cheaper operations.

In eval mode every batch norm is an affine map with fixed statistics, and the Filter Process's three
depth-wise branches and their grouped fusion are linear, so (per block)

* 1x1 conv + BN             -> one matrix product (BN folded into the weights),
* 1x3, 3x7, 7x15 depth-wise + grouped 3->1 fusion + BN -> one 7x15 depth-wise convolution,

and the Q, K and V convolutions of all heads become one matrix product. Activations stay
channel-major (B, C, F, T): each head's Q, K and V is then a contiguous block, so attention needs no
reshuffling (at batch 1 the op count, not arithmetic, sets the latency). The attention
normalisations depend on the data and stay. Outputs equal the eager model's to float rounding
(tests check |delta| < 1e-4 m). :class:`FusedFilterAttentionNet` is TorchScript-compatible
(``torch.jit.script``); the ``neural`` front-end runs it frozen.

Measured with ``benchmarks/frontend.py`` (0.2 s, batch 1, one thread, shared 2-core machine): eager
literal ops 11.8 ms, eager fast ops 4.2 ms, folded 2.8 ms, folded TorchScript 2.1 ms per segment.
Of the folded network's time about 0.3 ms is the GRU's 26 sequential steps and 0.15 ms the STFT
features; the rest is ~25 small ops per block, each costing more in dispatch than in arithmetic.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .features import filter_attention_features
from .filter_attention import FilterAttentionNet


def _bn_scale_shift(bn: nn.BatchNorm2d) -> tuple[Tensor, Tensor]:
    """An eval-mode batch norm as y = x * scale + shift (per channel)."""
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    return scale, bn.bias - bn.running_mean * scale


def _fold_pointwise(conv: nn.Conv2d, bn: nn.BatchNorm2d | None = None) -> tuple[Tensor, Tensor]:
    """A 1x1 conv (optionally followed by an eval-mode BN) as a (out, in) matrix and a bias."""
    weight = conv.weight.reshape(conv.out_channels, conv.in_channels)
    bias = conv.bias if conv.bias is not None else torch.zeros(conv.out_channels)
    if bn is not None:
        scale, shift = _bn_scale_shift(bn)
        weight = weight * scale[:, None]
        bias = bias * scale + shift
    return weight.contiguous(), bias.contiguous()


class FusedFilterAttentionNet(nn.Module):
    """The folded inference network; ``forward(audio)`` (batch, samples) -> distances (batch,) in m.

    Build it with :func:`fuse` from an eval-mode :class:`FilterAttentionNet`; it holds only folded
    tensors (buffers) and a copy of the GRU and regressor, and it cannot be trained.
    """

    def __init__(self, model: FilterAttentionNet) -> None:
        super().__init__()
        if model.training:
            raise ValueError("fuse an eval-mode model (call model.eval() first): batch norms fold only "
                             "with fixed statistics")
        self.n_fft, self.hop, self.n_bins, self.power = model.n_fft, model.hop, model.n_bins, model.power
        self.n_subbands, self.subband_bins = model.n_subbands, model.subband_bins
        self.n_blocks = len(model.blocks)
        first = model.blocks[0].attention
        self.n_heads = first.n_heads
        self.channels = model.input_conv.out_channels
        self.qk_channels = 2 * first.query.out_channels
        kh, kw = model.blocks[0].filter.big_kernel
        self.pad_f, self.pad_t = kh // 2, kw // 2
        self.norm_eps = first.query_norm.eps
        self.channel_eps = model.blocks[0].norm.eps
        with torch.no_grad():
            self.register_buffer("window", model.window.clone())
            w, b = _fold_pointwise(model.input_conv, model.input_bn)
            self.register_buffer("in_w", w)
            self.register_buffer("in_b", b)
            self.register_buffer("in_a", model.input_act.weight.reshape(()).clone())
            names = ("pw_w", "pw_b", "pw_a", "dw_w", "dw_b", "dw_a", "qkv_w", "qkv_b", "qkv_s", "qk_g", "qk_h",
                     "v_g", "v_h", "pr_w", "pr_b", "pr_a", "pr_g", "pr_h", "cn_g", "cn_h")
            stacks: dict[str, list[Tensor]] = {n: [] for n in names}
            for block in model.blocks:
                fp, at = block.filter, block.attention
                w, b = _fold_pointwise(fp.pointwise, fp.pointwise_bn)
                stacks["pw_w"].append(w)
                stacks["pw_b"].append(b)
                stacks["pw_a"].append(fp.pointwise_act.weight.reshape(()))
                dw, db = fp.folded_depthwise()
                scale, shift = _bn_scale_shift(fp.fusion_bn)
                stacks["dw_w"].append((dw * scale.view(-1, 1, 1, 1)).contiguous())  # (C, 1, kF, kT)
                stacks["dw_b"].append(db * scale + shift)
                stacks["dw_a"].append(fp.fusion_act.weight.reshape(()))
                stacks["qkv_w"].append(torch.cat((at.query.weight, at.key.weight, at.value.weight)).flatten(1))
                stacks["qkv_b"].append(torch.cat((at.query.bias, at.key.bias, at.value.bias)))
                stacks["qkv_s"].append(torch.cat((at.query_act.per_channel(), at.key_act.per_channel(),
                                                  at.value_act.per_channel())))
                stacks["qk_g"].append(torch.cat((at.query_norm.weight, at.key_norm.weight)))
                stacks["qk_h"].append(torch.cat((at.query_norm.bias, at.key_norm.bias)))
                stacks["v_g"].append(at.value_norm.weight)
                stacks["v_h"].append(at.value_norm.bias)
                w, b = _fold_pointwise(at.project)
                stacks["pr_w"].append(w)
                stacks["pr_b"].append(b)
                stacks["pr_a"].append(at.project_act.weight.reshape(()))
                stacks["pr_g"].append(at.project_norm.weight)
                stacks["pr_h"].append(at.project_norm.bias)
                stacks["cn_g"].append(block.norm.weight)
                stacks["cn_h"].append(block.norm.bias)
            for name, tensors in stacks.items():
                self.register_buffer(name, torch.stack([t.detach().clone() for t in tensors]).contiguous())
            w, b = _fold_pointwise(model.output_conv)
            self.register_buffer("out_w", w)
            self.register_buffer("out_b", b)
        self.gru = copy.deepcopy(model.gru)
        self.regressor = copy.deepcopy(model.regressor)
        for p in self.parameters():
            p.requires_grad_(False)
        self.eval()

    def _pointwise(self, x: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
        """A folded 1x1 conv on (B, C, F, T): one matrix product over the channel dim."""
        b, _, f, t = x.shape
        out = torch.baddbmm(bias.view(1, -1, 1).expand(b, -1, f * t), weight.expand(b, -1, -1), x.reshape(b, -1, f * t))
        return out.view(b, -1, f, t)

    def _normalise(self, g: Tensor, eps: float) -> Tensor:
        """(N, n, T) -> zero mean, unit variance over dim 1. The statistics are matrix products with a
        ones vector: strided reductions over a non-last dim are several times slower at these sizes."""
        n = g.shape[1]
        ones = torch.full((1, 1, n), 1.0 / n, dtype=g.dtype, device=g.device).expand(g.shape[0], 1, n)
        centred = g - torch.bmm(ones, g)
        var = torch.bmm(ones, centred * centred)
        return centred * torch.rsqrt(var + eps)

    def _frame_norm(self, x: Tensor, groups: int, gain: Tensor, shift: Tensor) -> Tensor:
        """Normalise each group of channels over (channels, F) per frame; gain and shift per channel."""
        b, c, f, t = x.shape
        g = self._normalise(x.reshape(b * groups, -1, t), self.norm_eps)
        return torch.addcmul(shift.view(1, c, 1, 1), g.view(b, c, f, t), gain.view(1, c, 1, 1))

    def frame_distances(self, audio: Tensor) -> Tensor:
        """Distance per STFT frame (batch, frames) in metres."""
        if audio.dim() == 1:
            audio = audio.unsqueeze(0)
        x = filter_attention_features(audio, self.window, n_fft=self.n_fft, hop=self.hop, n_bins=self.n_bins,
                                      power=self.power)
        b, t = x.shape[0], x.shape[-1]
        f, c = self.subband_bins, self.channels
        # Channel-major (B, C, F, T) throughout: every head's Q, K and V is then a contiguous
        # (channels * F, T) block, so attention needs no reshuffling, and 1x1 convs are plain GEMMs.
        h = F.prelu(self._pointwise(x.reshape(b, 4 * self.n_subbands, f, t), self.in_w, self.in_b), self.in_a)
        nqk = self.qk_channels
        half = nqk // 2
        heads = self.n_heads
        for i in range(self.n_blocks):
            # Filter Process: 1x1 conv + BN, PReLU, folded depth-wise + fusion + BN, PReLU, residual.
            y = F.prelu(self._pointwise(h, self.pw_w[i], self.pw_b[i]), self.pw_a[i])
            # mkldnn's depth-wise conv is ~15x faster on channels-last input than on NCHW here.
            z = F.conv2d(y.contiguous(memory_format=torch.channels_last), self.dw_w[i], self.dw_b[i],
                         padding=(self.pad_f, self.pad_t), groups=c)
            h = h + F.prelu(z, self.dw_a[i]).contiguous()
            # Self-attention along time: Q, K and V of all heads from one matrix product.
            qkv = F.prelu(self._pointwise(h, self.qkv_w[i], self.qkv_b[i]), self.qkv_s[i])
            qk = self._frame_norm(qkv[:, :nqk], 2 * heads, self.qk_g[i], self.qk_h[i])
            v = self._frame_norm(qkv[:, nqk:], heads, self.v_g[i], self.v_h[i]).reshape(b, heads, -1, t)
            q = qk[:, :half].reshape(b, heads, -1, t)
            k = qk[:, half:].reshape(b, heads, -1, t)
            scores = torch.matmul(q.transpose(-1, -2), k) * (q.shape[2] ** -0.5)  # (B, H, T, T)
            att = torch.matmul(v, torch.softmax(scores, dim=-1).transpose(-1, -2))  # (B, H, C/H * F, T)
            p = F.prelu(self._pointwise(att.reshape(b, c, f, t), self.pr_w[i], self.pr_b[i]), self.pr_a[i])
            h = h + self._frame_norm(p, 1, self.pr_g[i], self.pr_h[i])
            # Channel norm: over C at every (f, t).
            hn = self._normalise(h.reshape(b, c, f * t), self.channel_eps).view(b, c, f, t)
            h = torch.addcmul(self.cn_h[i].view(1, c, 1, 1), hn, self.cn_g[i].view(1, c, 1, 1))
        y = self._pointwise(h, self.out_w, self.out_b).reshape(b, f, t).transpose(1, 2)  # (B, T, F)
        out, _ = self.gru(y)
        return F.relu(self.regressor(out)).squeeze(-1)

    def forward(self, audio: Tensor) -> Tensor:
        """Distance per segment (batch,) in metres."""
        return self.frame_distances(audio).mean(dim=-1)


def fuse(model: FilterAttentionNet) -> FusedFilterAttentionNet:
    """The folded inference copy of an eval-mode model (the model itself is left unchanged)."""
    if not isinstance(model, FilterAttentionNet):
        raise TypeError(f"fuse() folds a FilterAttentionNet, got {type(model).__name__}")
    return FusedFilterAttentionNet(model)
