"""Inference-time folding of a trained :class:`FilterAttentionNet` into fewer, cheaper operations.

In eval mode every batch norm is an affine map with fixed statistics, and the Filter Process's three
depth-wise branches and their grouped fusion are linear, so (per block)

* 1x1 conv + BN             -> one matrix product (BN folded into the weights),
* 1x3, 3x7, 7x15 depth-wise + grouped 3->1 fusion + BN -> one 7x15 depth-wise convolution,

and the Q, K and V convolutions of all heads become one matrix product. Activations are time-major
rows (B * T * F, C): every 1x1 conv is one ``addmm``, every norm one layer norm, and the same memory
is the channels-last image the depth-wise conv wants. The Q/K/V columns are ordered (channel, head),
so each head's (T, F * channels) block comes out of one 2-D transpose. V's affine passes through the
attention into the projection (softmax rows sum to one) and the Q/K affines move to the query side.
The attention normalisations depend on the data and stay (over a head's (bin, channel) vector per frame,
or over its channels per bin for ``attention_norm="bin"``); the input front is the model's
(:func:`frontends.features.front_signal`). Outputs equal the eager model's to float
rounding (tests check |delta| < 1e-4 m). :class:`FusedFilterAttentionNet` is TorchScript-compatible
(``torch.jit.script``); the ``neural`` front-end runs it frozen with ``onnxruntime: false``.
:class:`AudioBody` is the same network with the STFT as matrix products by the windowed DFT (a radix-4
split), for one onnxruntime graph (:mod:`frontends.onnxrt`, the default runner on CPU).

Measured with ``benchmarks/frontend.py`` (0.2 s, batch 1, one thread, shared 2-core machine): see the
README's network table; at batch 1 the op count, not arithmetic, sets the latency.
"""

import copy
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .features import PEAK_EPS, authors_pad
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


def _per_frame(values: Tensor, heads: int, bins: int) -> Tensor:
    """Per-channel values of the Q heads, (heads * c,) -> (heads, 1, bins * c): one row per head laid out
    as a head's (bin, channel) vector."""
    c = values.numel() // heads
    return values.view(heads, 1, 1, c).expand(heads, 1, bins, c).reshape(heads, 1, -1)


def _bin_norm(x: Tensor, mean: Tensor, eps: float) -> Tensor:
    """Layer norm (no affine) over each group of columns that the averaging matrix ``mean`` joins
    (``M[i, j] = 1 / n`` for the ``n`` columns ``i, j`` of one group, else 0): ``d = x - x M``,
    ``d / sqrt((d * d) M + eps)``."""
    d = x - torch.matmul(x, mean)
    return d * torch.rsqrt(torch.matmul(d * d, mean) + eps)


class FusedFilterAttentionNet(nn.Module):
    """The folded inference network; ``forward(audio)`` (batch, samples) -> distances (batch,) in m.

    Build it with :func:`fuse` from an eval-mode :class:`FilterAttentionNet`; it holds only folded
    tensors (buffers), the PReLU slopes as numbers, and a copy of the GRU and regressor, and it
    cannot be trained. See the module docstring for what is folded and how.
    """

    # TorchScript types these attributes from the class annotations (so this module evaluates its
    # annotations eagerly: no ``from __future__ import annotations``).
    pw_a: list[float]
    dw_a: list[float]
    pr_a: list[float]

    def __init__(self, model: FilterAttentionNet) -> None:
        super().__init__()
        if model.training:
            raise ValueError("fuse an eval-mode model (call model.eval() first): batch norms fold only "
                             "with fixed statistics")
        self._take_sizes(model)
        with torch.no_grad():
            self._fold_input(model)
            self._fold_blocks(model)
            self._fold_output(model)
        self._build_dft()
        self.gru = copy.deepcopy(model.gru)
        self.regressor = copy.deepcopy(model.regressor)
        for p in self.parameters():
            p.requires_grad_(False)
        self.eval()

    def _take_sizes(self, model: FilterAttentionNet) -> None:
        """The model's sizes, norm constants and input front, as plain numbers."""
        self.n_fft, self.hop, self.n_bins, self.power = model.n_fft, model.hop, model.n_bins, model.power
        self.n_subbands, self.subband_bins = model.n_subbands, model.subband_bins
        self.n_blocks = len(model.blocks)
        first = model.blocks[0].attention
        self.n_heads, self.att_channels, self.value_channels = first.n_heads, first.att_channels, first.value_channels
        self.channels = model.input_conv.out_channels
        kh, kw = model.blocks[0].filter.big_kernel
        self.pad_f, self.pad_t = kh // 2, kw // 2
        self.norm_eps = float(first.query_norm.eps)
        self.channel_eps = float(model.blocks[0].norm.eps)
        self.tiny = float(torch.finfo(torch.float32).tiny)
        self.peak_eps = float(PEAK_EPS)
        # The authors' front: x / (peak + eps), then this much more reflect padding (0: the project's front).
        self.extra_pad = authors_pad(self.n_fft, self.hop) if model.front == "authors" else 0
        self.per_bin_norm = model.attention_norm == "bin"
        # Per-bin attention norms as matrix products on the rows of Q, K, V before the heads are gathered: a
        # row is one (frame, bin), its columns (channel, head), so a head's channel mean, broadcast back over
        # its channels, is the row times an averaging matrix that joins the columns of one head.
        # onnxruntime's LayerNormalization over 4 or 8 values per row costs several times more. Registered for
        # either norm: TorchScript compiles both branches of from_features.
        heads, att_c, val_c = self.n_heads, self.att_channels, self.value_channels
        qk_head = torch.arange(2 * heads * att_c) % (2 * heads)
        v_head = torch.arange(heads * val_c) % heads
        self.register_buffer("qk_bin_mean", (qk_head[:, None] == qk_head[None, :]).float() / att_c)
        self.register_buffer("v_bin_mean", (v_head[:, None] == v_head[None, :]).float() / val_c)
        # Scalar PReLU slopes become leaky-ReLU slopes (plain numbers, fast kernels).
        self.in_a = float(model.input_act.weight.detach())
        self.pw_a, self.dw_a, self.pr_a = [], [], []

    def _fold_input(self, model: FilterAttentionNet) -> None:
        """The STFT window, and the input 1x1 conv with its batch norm as one matrix product."""
        self.register_buffer("window", model.window.clone())
        w, b = _fold_pointwise(model.input_conv, model.input_bn)
        # The features arrive as rows (frame, bin) x columns (feature k, subband n) = k * N + n, the
        # network's own input channel order.
        self.register_buffer("in_wt", w.t().contiguous())
        self.register_buffer("in_b", b.clone())

    def _fold_blocks(self, model: FilterAttentionNet) -> None:
        """Every block's folded tensors, stacked over the blocks into one buffer per kind."""
        stacks: dict[str, list[Tensor]] = {name: [] for name in (
            "pw_wt", "pw_b", "dw_w", "dw_b", "qkv_wt", "qkv_b", "qkv_s", "q_g", "q_h", "pr_wt", "pr_b",
            "pr_g", "pr_h", "cn_g", "cn_h")}
        heads, att_c, val_c = self.n_heads, self.att_channels, self.value_channels
        nqk = 2 * heads * att_c
        qk_order = torch.arange(nqk).view(2 * heads, att_c).t().reshape(-1)
        value_order = torch.arange(heads * val_c).view(heads, val_c).t().reshape(-1)
        qkv_order = torch.cat((qk_order, nqk + value_order))
        for block in model.blocks:
            for name, tensor in self._fold_filter(block.filter).items():
                stacks[name].append(tensor)
            for name, tensor in self._fold_attention(block.attention, qkv_order, value_order).items():
                stacks[name].append(tensor)
            stacks["cn_g"].append(block.norm.weight)
            stacks["cn_h"].append(block.norm.bias)
        for name, tensors in stacks.items():
            self.register_buffer(name, torch.stack([t.detach().clone() for t in tensors]).contiguous())
        self.slopes_below_one = bool((self.qkv_s <= 1).all())

    def _fold_filter(self, fp: Any) -> dict[str, Tensor]:
        """A block's Filter Process: the 1x1 conv + BN, and the depth-wise filters + fusion + BN as one
        depth-wise conv (its slopes go to ``pw_a`` and ``dw_a``)."""
        w, b = _fold_pointwise(fp.pointwise, fp.pointwise_bn)
        self.pw_a.append(float(fp.pointwise_act.weight.detach()))
        dw, db = fp.folded_depthwise()
        s, sh = _bn_scale_shift(fp.fusion_bn)
        self.dw_a.append(float(fp.fusion_act.weight.detach()))
        # Time-major activations are a channels-last (B, C, T, F) tensor: the kernel's axes swap.
        return {"pw_wt": w.t(), "pw_b": b, "dw_w": (dw * s.view(-1, 1, 1, 1)).transpose(2, 3),
                "dw_b": db * s + sh}

    def _fold_attention(self, at: Any, qkv_order: Tensor, value_order: Tensor) -> dict[str, Tensor]:
        """A block's attention: one Q/K/V product, the norms' affines moved where softmax ignores or passes
        them, and the output projection (its slope goes to ``pr_a``)."""
        heads, f = self.n_heads, self.subband_bins
        scale = float(f * self.att_channels) ** -0.5  # the attention's 1 / sqrt(d), d = att_channels * F
        out: dict[str, Tensor] = {}
        # Output columns ordered (channel, head) rather than (head, channel): each head's rows then come out
        # of one plain 2-D transpose of the (rows * channels, heads) product, the fastest transpose
        # onnxruntime has (a 5-D permute costs several times more).
        wqkv = torch.cat((at.query.weight, at.key.weight, at.value.weight)).flatten(1)
        out["qkv_wt"] = wqkv.t()[:, qkv_order]
        out["qkv_b"] = torch.cat((at.query.bias, at.key.bias, at.value.bias))[qkv_order]
        out["qkv_s"] = torch.cat((at.query_act.per_channel(), at.key_act.per_channel(),
                                  at.value_act.per_channel()))[qkv_order]
        # Scores q'.k' with q' = g_q q^ + s_q and k' = g_k k^ (^: normalised) differ, per query frame, only
        # by terms constant over the key frames, which softmax ignores; so all of the affine goes on the
        # query side: q'' = g_q g_k q^ + s_q g_k, k'' = k^ (scale folded in).
        gq, sq, gk = at.query_norm.weight, at.query_norm.bias, at.key_norm.weight
        out["q_g"] = _per_frame(gq * gk * scale, heads, f)
        out["q_h"] = _per_frame(sq * gk * scale, heads, f)
        # Softmax rows sum to one, so V's affine passes through the attention and folds into the
        # projection: W (g_v A v^ + s_v) + b = (W diag g_v) A v^ + (W s_v + b).
        w, b = _fold_pointwise(at.project)
        gv, sv = at.value_norm.weight, at.value_norm.bias
        out["pr_wt"] = (w * gv.view(1, -1)).t()[value_order]  # input rows (channel, head) too
        out["pr_b"] = b + w @ sv
        self.pr_a.append(float(at.project_act.weight.detach()))
        # The projection norm is over (F, C) per frame: a layer norm over F * C values whose gain and shift
        # repeat per channel (per bin: a layer norm over C).
        repeat = 1 if self.per_bin_norm else f
        out["pr_g"] = at.project_norm.weight.repeat(repeat)
        out["pr_h"] = at.project_norm.bias.repeat(repeat)
        return out

    def _fold_output(self, model: FilterAttentionNet) -> None:
        """The output 1x1 conv as one matrix product."""
        w, b = _fold_pointwise(model.output_conv)
        self.register_buffer("out_wt", w.t().contiguous())
        self.register_buffer("out_b", b.clone())

    def _build_dft(self) -> None:
        """The DFT STFT of :meth:`features_dft`: four radix-4 kernels when the frame is four hops (the
        paper's 512 / 128) and the bins split evenly into residues mod 4, else one dense DFT conv kernel."""
        self.radix4 = self.n_fft == 4 * self.hop and self.n_bins % 4 == 0 and self.subband_bins % 4 == 0
        if self.radix4:
            quarters, kernels = self._radix4_kernels()
            self.register_buffer("quarter_windows", quarters, persistent=False)
            for r, kernel in enumerate(kernels):
                self.register_buffer(f"dft{r}", kernel, persistent=False)
        else:
            self.register_buffer("dft", self._dft_kernel(), persistent=False)

    def features(self, audio: Tensor) -> Tensor:
        """The paper's input features, time-major: (batch, T, F, 4 * N), the last dim ordered (feature,
        subband), so that each (segment, frame, bin of the subband) is one row of the input 1x1 conv."""
        x = self._front(audio)
        spec = torch.stft(x, n_fft=self.n_fft, hop_length=self.hop, window=self.window,
                          center=True, pad_mode="reflect", return_complex=True)
        ri = torch.view_as_real(spec[:, : self.n_bins])  # (B, bins, T, 2)
        b, t = audio.shape[0], x.shape[-1] // self.hop + 1
        n, f = self.n_subbands, self.subband_bins
        parts = self._feature_parts(ri[..., 0], ri[..., 1])
        # Stacking views ordered (B, T, F, N) writes the (row, column) layout in the one copy.
        return torch.stack([p.view(b, n, f, t).permute(0, 3, 2, 1) for p in parts], dim=-2).view(b, t, f, 4 * n)

    def _front(self, audio: Tensor) -> Tensor:
        """The model's input front (:func:`frontends.features.front_signal`): the peak-normalised audio, and
        for the authors' front ``x / (peak + eps)`` reflect-padded by ``extra_pad`` samples on each side."""
        peak = audio.abs().amax(dim=-1, keepdim=True)
        if self.extra_pad == 0:
            return audio / peak.clamp_min(self.peak_eps)
        x = (audio / (peak + self.peak_eps)).unsqueeze(1)
        return F.pad(x, (self.extra_pad, self.extra_pad), mode="reflect").squeeze(1)

    def _feature_parts(self, re: Tensor, im: Tensor) -> list[Tensor]:
        """[Re, Im] of |X|^power e^{j phase}, then [sin, cos] of the phase (0 where |X| = 0: sin 0, cos 1)."""
        power2 = re * re + im * im
        zero = power2 == 0
        power2 = power2.clamp_min(self.tiny)
        unit = torch.rsqrt(power2)  # 1 / |X|
        # |X|^(power - 1); for the paper's power 0.5 that is sqrt(1 / |X|), cheaper than a general power.
        compressed = torch.sqrt(unit) if self.power == 0.5 else power2.pow((self.power - 1.0) / 2.0)
        return [re * compressed, im * compressed, im * unit, torch.addcmul(zero.to(re.dtype), re, unit)]

    def _dft_kernel(self) -> Tensor:
        """The windowed DFT of the kept bins as a (2 * bins, 1, n_fft) conv kernel: rows Re then Im, each in
        (bin within subband f, subband n) order, so the conv's output is already the feature layout."""
        n, f = self.n_subbands, self.subband_bins
        bins = (torch.arange(f).view(f, 1) + torch.arange(n).view(1, n) * f).reshape(-1)  # row f * N + n
        phase = 2 * torch.pi * bins.double().view(-1, 1) * torch.arange(self.n_fft).double().view(1, -1) / self.n_fft
        window = self.window.double().view(1, -1)
        # X[k] = sum_m w[m] x[m] exp(-2 pi i k m / n_fft): Re with cos, Im with -sin.
        return torch.cat((torch.cos(phase) * window, -torch.sin(phase) * window)).float().unsqueeze(1)

    def _radix4_kernels(self) -> tuple[Tensor, list[Tensor]]:
        """The window's four quarters (4, 1, hop) and, per residue r = 0..3, the real matrix taking a frame's
        combined quarters to its bins k = 4m + r: (hop, 2 * bins / 4) for r = 0, 2 (input u or v), (2 * hop,
        2 * bins / 4) for r = 1, 3 (input [p, q]); columns ordered (Re/Im, bin within subband / 4, subband).

        With the frame's windowed quarters x0..x3 and k = 4m + r, X[k] = sum_n e^{-2 pi i k n / n_fft} z_r[n],
        z_r = sum_j (-i)^{rj} x_j: z_0 = u = x0 + x1 + x2 + x3, z_2 = v = x0 - x1 + x2 - x3,
        z_1 = p - iq and z_3 = p + iq with p = x0 - x2, q = x1 - x3. That is 2.5 M multiply-adds for 0.2 s
        instead of the dense DFT's 6.8 M."""
        hop, n, f = self.hop, self.n_subbands, self.subband_bins
        quarters = self.window.double().view(4, 1, hop)
        # Bin k = subband * F + f with f = 4a + r: m = subband * F / 4 + a, ordered (a, subband).
        m = (torch.arange(f // 4).view(-1, 1) + torch.arange(n).view(1, -1) * (f // 4)).reshape(-1).double()
        samples = torch.arange(hop).double().view(-1, 1)
        kernels = []
        for r in range(4):
            phase = 2 * torch.pi * (4 * m.view(1, -1) + r) * samples / self.n_fft  # (hop, bins / 4)
            c, s = torch.cos(phase), -torch.sin(phase)  # e^{-i phase} = c + i s
            if r in (0, 2):  # z real: Re = z c, Im = z s
                re, im = c, s
            elif r == 1:  # z = p - iq: Re = p c + q s, Im = p s - q c
                re, im = torch.cat((c, s)), torch.cat((s, -c))
            else:  # z = p + iq: Re = p c - q s, Im = p s + q c
                re, im = torch.cat((c, -s)), torch.cat((s, c))
            kernels.append(torch.cat((re, im), dim=1).float().contiguous())
        return quarters.float(), kernels

    def _spectrum_radix4(self, padded: Tensor, t: int) -> Tensor:
        """The windowed STFT (T = ``t`` frames) of the kept bins of the reflect-padded (batch, 1, samples)
        signal as (batch, T, 2, F, N) (Re/Im, bin within subband, subband)."""
        b, hop = padded.shape[0], self.hop
        # Frame t is blocks t .. t + 3 of the padded signal: its quarter j is one slice of the blocks.
        blocks = padded.reshape(b, -1)[:, : (t + 3) * hop].reshape(b, t + 3, hop)
        x0, x1, x2, x3 = [blocks[:, j: j + t] * self.quarter_windows[j] for j in range(4)]
        s02, s13 = x0 + x2, x1 + x3
        pq = torch.cat((x0 - x2, x1 - x3), dim=-1)
        parts = [torch.matmul(s02 + s13, self.dft0), torch.matmul(pq, self.dft1),
                 torch.matmul(s02 - s13, self.dft2), torch.matmul(pq, self.dft3)]
        f, n = self.subband_bins, self.n_subbands
        # Residue r holds bins f = 4a + r: interleaving the four (Re/Im, a, N) blocks gives (Re/Im, f, N).
        return torch.stack([p.view(b, t, 2, f // 4, n) for p in parts], dim=4).view(b, t, 2, f, n)

    def features_dft(self, audio: Tensor) -> Tensor:
        """:meth:`features` with the STFT as matrix products by the windowed DFT (a radix-4 split, or one
        strided convolution; same values to float rounding where bins hold signal): plain operators that
        an ONNX runtime runs fast."""
        f, n = self.subband_bins, self.n_subbands
        x = self._front(audio)
        padded = F.pad(x.unsqueeze(1), (self.n_fft // 2, self.n_fft // 2), mode="reflect")
        b, t = audio.shape[0], x.shape[-1] // self.hop + 1
        if self.radix4:
            spec = self._spectrum_radix4(padded, t)
        else:
            conv = F.conv1d(padded, self.dft, stride=self.hop)  # (B, 2 * bins, T), rows (Re/Im, f, N)
            spec = conv.transpose(1, 2).reshape(b, t, 2, f, n)
        parts = self._feature_parts(spec[:, :, 0], spec[:, :, 1])
        return torch.stack(parts, dim=3).view(b, t, f, 4 * n)

    def from_features(self, features: Tensor) -> Tensor:
        """Distance per frame (batch, T) in metres from :meth:`features` (batch, T, F, 4 * N)."""
        # Only the batch and frame counts are read from the input: traced for ONNX, they stay symbolic.
        b, t = features.shape[0], features.shape[1]
        f, c, heads = self.subband_bins, self.channels, self.n_heads
        att_c, val_c = self.att_channels, self.value_channels
        nqk = 2 * heads * att_c
        rows = b * t * f
        x = features.reshape(rows, 4 * self.n_subbands)
        # Activations are time-major rows (B * T * F, C): a 1x1 conv is one matrix product, and the
        # same memory is a channels-last (B, C, T, F) image for the depth-wise conv (mkldnn's fast path).
        h = F.leaky_relu(torch.addmm(self.in_b, x, self.in_wt), self.in_a)
        for i in range(self.n_blocks):
            # Filter Process: 1x1 conv + BN, PReLU, folded depth-wise + fusion + BN, PReLU, residual.
            y = F.leaky_relu_(torch.addmm(self.pw_b[i], h, self.pw_wt[i]), self.pw_a[i])
            # The activation right on the conv's output, so that onnxruntime fuses the two.
            z = F.leaky_relu_(F.conv2d(y.view(b, t, f, c).permute(0, 3, 1, 2), self.dw_w[i], self.dw_b[i],
                                       padding=(self.pad_t, self.pad_f), groups=c), self.dw_a[i])
            h = h + z.permute(0, 2, 3, 1).reshape(rows, c)
            # Self-attention along time: Q, K and V of all heads from one matrix product; each head's
            # vectors gathered as (B, heads, T, F * channels) and normalised by one layer norm.
            a = torch.addmm(self.qkv_b[i], h, self.qkv_wt[i])
            # PReLU with slopes <= 1 is max(a, slope * a): as fast in torch, and onnxruntime's PRelu
            # with per-channel slopes is several times slower than Mul + Max.
            a = torch.maximum(a, a * self.qkv_s[i]) if self.slopes_below_one else F.prelu(a, self.qkv_s[i])
            qk, v = a[:, :nqk], a[:, nqk:]
            if self.per_bin_norm:  # over each head's channels at every (frame, bin): one row's columns
                qk = _bin_norm(qk, self.qk_bin_mean, self.norm_eps)
                v = _bin_norm(v, self.v_bin_mean, self.norm_eps)
            # Columns are (channel, head): a transpose of (B, T * F * channels, heads) gives each head's
            # (T, F * channels) block, its vectors in (bin, channel) order.
            qk = qk.reshape(b, t * f * att_c, 2 * heads).transpose(1, 2).reshape(b, 2 * heads, t, f * att_c)
            v = v.reshape(b, t * f * val_c, heads).transpose(1, 2).reshape(b, heads, t, f * val_c)
            if not self.per_bin_norm:
                qk = F.layer_norm(qk, (f * att_c,), eps=self.norm_eps)
                v = F.layer_norm(v, (f * val_c,), eps=self.norm_eps)
            q = torch.addcmul(self.q_h[i], qk[:, :heads], self.q_g[i])
            weights = torch.softmax(torch.matmul(q, qk[:, heads:].transpose(-1, -2)), dim=-1)  # (B, H, T, T)
            # Back to rows with (channel, head) columns, the order of the projection's input rows.
            o = torch.matmul(weights, v).view(b, heads, t * f * val_c).transpose(1, 2).reshape(rows, c)
            p = F.leaky_relu_(torch.addmm(self.pr_b[i], o, self.pr_wt[i]), self.pr_a[i])
            if self.per_bin_norm:
                h = h + F.layer_norm(p, (c,), self.pr_g[i], self.pr_h[i], self.norm_eps)
            else:
                h = h + F.layer_norm(p.view(b * t, f * c), (f * c,), self.pr_g[i], self.pr_h[i],
                                     self.norm_eps).view(rows, c)
            # Channel norm: over C at every (frame, bin).
            h = F.layer_norm(h, (c,), self.cn_g[i], self.cn_h[i], self.channel_eps)
        out, _ = self.gru(torch.addmm(self.out_b, h, self.out_wt).view(b, t, f))
        return F.relu(self.regressor(out)).squeeze(-1)

    def frame_distances(self, audio: Tensor) -> Tensor:
        """Distance per STFT frame (batch, frames) in metres."""
        if audio.dim() == 1:
            audio = audio.unsqueeze(0)
        return self.from_features(self.features(audio))

    def forward(self, audio: Tensor) -> Tensor:
        """Distance per segment (batch,) in metres."""
        return self.frame_distances(audio).mean(dim=-1)


class AudioBody(nn.Module):
    """``audio (batch, samples) -> distances (batch,)`` of a folded network with the STFT as matrix products
    by the windowed DFT (:meth:`FusedFilterAttentionNet.features_dft`): the whole network, peak normalisation
    included, as plain operators, for export to one ONNX graph with symbolic batch and length."""

    def __init__(self, fused: FusedFilterAttentionNet) -> None:
        super().__init__()
        self.fused = fused

    def forward(self, audio: Tensor) -> Tensor:
        return self.fused.from_features(self.fused.features_dft(audio)).mean(dim=-1)


def fuse(model: FilterAttentionNet) -> FusedFilterAttentionNet:
    """The folded inference copy of an eval-mode model (the model itself is left unchanged)."""
    if not isinstance(model, FilterAttentionNet):
        raise TypeError(f"fuse() folds a FilterAttentionNet, got {type(model).__name__}")
    return FusedFilterAttentionNet(model)


def example_segments(batch: int, samples: int = 3200) -> torch.Tensor:
    """A (batch, samples) tensor of sparse pulses (every 7th sample at 0.5): the input on which the folded
    network is traced and warmed up (0.2 s at 16 kHz by default; any non-silent segment would do)."""
    example = torch.zeros(batch, samples)
    example[:, ::7] = 0.5
    return example
