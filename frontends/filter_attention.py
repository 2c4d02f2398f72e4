"""The paper's Filter-Attention distance network (Section III-B, Table "Model Implementation Parameters").

Raw 16 kHz audio of any length -> STFT features [Re, Im, sin, cos] (4 x 256 x T) -> 16 subbands of
16 bins stacked as 64 x 16 x T -> 1x1 conv to C = 32, BN, PReLU -> 4 Filter-Attention blocks ->
1x1 conv to one channel -> a 16-dim vector per frame -> GRU(32) -> linear -> ReLU: a distance per
frame (m); the segment's distance is the mean over frames.

With the defaults the network has 42,911 trainable parameters:

=====================================  ======
input 1x1 conv 64->32 + BN + PReLU      2,145
per FA block: Filter Process            5,538
  (1x1 conv 1,056, BN 64, PReLU 1, depth-wise 1x3/3x7/7x15 4,224, grouped fusion 128, BN 64, PReLU 1)
per FA block: Self-Attention            3,373
  (Q, K: 4 heads x (conv 132 + PReLU 1 + norm 8); V: 4 x (264 + 1 + 16); projection 1,056 + 1 + 64)
per FA block: channel norm                 64
output conv 33, GRU 4,800, linear 33    4,866
total: 2,145 + 4 x 8,975 + 4,866       42,911
=====================================  ======

Every normalisation has one gain and one bias per channel (the count above depends on it). The
attention's "normalisation over channels and frequency" is taken per frame (``attention_norm="frame"``,
the default, as the paper writes it) or over channels alone at every (frequency, frame) bin
(``attention_norm="bin"``, what the paper authors' released code computes); the final channel
normalisation is over channels at every bin. Subband stacking puts feature k of subband n in channel
k * N + n, which makes it a view. ``front`` picks the input front (:func:`~frontends.features.front_signal`):
the project's (``"project"``) or the authors' code's (``"authors"``: another reflect padding, 3 more frames).

Two forward paths compute the same function with the same parameters and gradients:

* *literal* (``model.literal = True``): each operation as the paper lists it, on (B, C, F, T)
  tensors; used to count MACs and as the reference in tests; about 43 samples per CPU-second
  for training here (batch 84, 0.2 s);
* *fast* (default, for training): activations time-major (B, T, F, C), so 1x1 convs are matrix
  products and the norms are torch's fused group/layer norms; the three depth-wise branches and
  their grouped fusion (all linear) are folded into one 7x15 depth-wise conv built from the same
  parameters at every step, run on a channels-last view (mkldnn's fast path); every head's Q and
  K come from one matrix product; attention is ``F.scaled_dot_product_attention``; PReLU and the
  depth-wise conv have hand-written backwards. About 175 samples per CPU-second, 4x the literal
  path (``benchmarks/model_step.py``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .features import FRONTS, check_audio_tensor, filter_attention_features


class GroupFrameNorm(nn.Module):
    """Normalise each group of ``channels_per_group`` channels over (channels, frequency) per frame, or
    (``per_bin``) over the group's channels alone at every (frequency, frame) bin.

    Input (batch, groups * channels_per_group, F, T); mean and (biased) variance over the group's
    channels and F, separately for every frame (``per_bin``: over the group's channels, separately for
    every bin); then one gain and bias per channel.
    """

    def __init__(self, groups: int, channels_per_group: int, eps: float = 1e-5, per_bin: bool = False) -> None:
        super().__init__()
        self.groups = groups
        self.channels_per_group = channels_per_group
        self.eps = eps
        self.per_bin = per_bin
        channels = groups * channels_per_group
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))

    def forward(self, x: Tensor) -> Tensor:
        b, c, f, t = x.shape
        g = x.view(b, self.groups, self.channels_per_group, f, t) if self.per_bin else \
            x.view(b, self.groups, self.channels_per_group * f, t)
        var, mean = torch.var_mean(g, dim=2, unbiased=False, keepdim=True)
        g = (g - mean) * torch.rsqrt(var + self.eps)
        return g.view(b, c, f, t) * self.weight.view(1, c, 1, 1) + self.bias.view(1, c, 1, 1)

    def fast(self, h: Tensor) -> Tensor:
        """The same normalisation on a time-major (B, T, F, C) tensor, with torch's fused group norm."""
        return _group_norm_btfc(h, self.groups, self.weight, self.bias, self.eps, self.per_bin)


class ChannelNorm(nn.Module):
    """Normalise over channels at every (frequency, frame) bin, then a gain and bias per channel."""

    def __init__(self, channels: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))

    def forward(self, x: Tensor) -> Tensor:
        var, mean = torch.var_mean(x, dim=1, unbiased=False, keepdim=True)
        c = x.shape[1]
        return (x - mean) * torch.rsqrt(var + self.eps) * self.weight.view(1, c, 1, 1) + self.bias.view(1, c, 1, 1)

    def fast(self, h: Tensor) -> Tensor:
        """The same normalisation on a time-major (B, T, F, C) tensor (a layer norm over the last dim)."""
        return F.layer_norm(h, (h.shape[-1],), self.weight, self.bias, self.eps)


class HeadPReLU(nn.Module):
    """A PReLU with one slope per group of channels (a head), as a per-head ``nn.PReLU()`` would have."""

    def __init__(self, groups: int, channels_per_group: int, init: float = 0.25) -> None:
        super().__init__()
        self.channels_per_group = channels_per_group
        self.weight = nn.Parameter(torch.full((groups,), init))

    def per_channel(self) -> Tensor:
        return self.weight.repeat_interleave(self.channels_per_group)

    def forward(self, x: Tensor) -> Tensor:
        return F.prelu(x, self.per_channel())


def _group_norm_btfc(h: Tensor, groups: int, weight: Tensor, bias: Tensor, eps: float, per_bin: bool) -> Tensor:
    """Group norm of a time-major (B, T, F, C) tensor's channel groups: over (F, group's channels) per
    frame, or over the group's channels per (frame, bin) when ``per_bin``."""
    b, t, f, c = h.shape
    if per_bin:
        return F.group_norm(h.reshape(-1, c), groups, weight, bias, eps).view(b, t, f, c)
    out = F.group_norm(_as_nchw(h.reshape(b * t, f, 1, c)), groups, weight, bias, eps)
    return _as_btfc(out).view(b, t, f, c)


def _same_padding(kernel: Sequence[int]) -> tuple[int, int]:
    return kernel[0] // 2, kernel[1] // 2


# The fast path keeps activations time-major, (B, T, F, C) contiguous: 1x1 convs are then plain
# matrix products over the last dim, the norms are torch's fused layer/group norms, and the same
# memory seen as (B, C, T, F) is a channels-last NCHW tensor, which is what makes mkldnn's
# depth-wise convolution and batch norm fast on CPU (its NCHW kernels for 7x15 are far slower).
def _as_nchw(h: Tensor) -> Tensor:
    """(B, T, F, C) contiguous -> the same memory viewed as a channels-last (B, C, T, F) tensor."""
    return h.permute(0, 3, 1, 2)


def _as_btfc(x: Tensor) -> Tensor:
    """A channels-last (B, C, T, F) tensor -> the same memory viewed as contiguous (B, T, F, C)."""
    return x.permute(0, 2, 3, 1)


class _LastDimPReLU(torch.autograd.Function):
    """PReLU over the last dim of a tensor with a hand-written backward: torch's generic PReLU
    backward is about 4x slower on CPU than the few fused passes below, and there are 21 per step."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor) -> Tensor:
        ctx.save_for_backward(x, weight)
        return F.prelu(x, weight) if weight.numel() == 1 else _as_btfc(F.prelu(_as_nchw(x), weight))

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, Tensor]:
        x, weight = ctx.saved_tensors
        grad = grad.contiguous()
        negative = x.clamp_max(0.0)  # min(x, 0): d/dw = sum grad * min(x, 0)
        c = weight.numel()
        if c == 1:
            # One slope: torch's leaky-ReLU backward is a single fast pass for d/dx.
            grad_x = torch.ops.aten.leaky_relu_backward(grad, x, float(weight), False)
            grad_w = torch.dot(grad.view(-1), negative.view(-1)).view(1)
        else:
            passed = torch.ops.aten.threshold_backward(grad, x, 0.0)  # grad where x > 0, else 0
            grad_x = torch.addcmul(passed, grad - passed, weight)  # grad (x > 0) or w * grad (x <= 0)
            grad_w = (grad * negative).view(-1, c).sum(0)
        return grad_x, grad_w


class _DepthwiseConv(torch.autograd.Function):
    """Depth-wise "same" convolution of a channels-last (B, C, T, F) view with a hand-written backward.

    torch's (mkldnn's) weight gradient for this 7x15 depth-wise conv costs many times its forward. Here
    it is the correlation of each (segment, channel) plane with its output gradient, run as one forward
    depth-wise conv with B * C channels (the gradient plane as the kernel), then summed over the batch
    (``benchmarks/training.py`` times both). The input gradient is the forward conv with the kernel
    flipped.
    """

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor | None, padding: tuple[int, int]) -> Tensor:
        ctx.save_for_backward(x, weight)
        ctx.padding = padding
        ctx.has_bias = bias is not None
        return F.conv2d(x, weight, bias, padding=padding, groups=x.shape[1])

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, Tensor | None, Tensor | None, None]:
        x, weight = ctx.saved_tensors
        b, c, t, f = x.shape
        grad_x = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:
            grad_x = F.conv2d(grad, weight.flip(2, 3), None, padding=ctx.padding, groups=c)
        if ctx.needs_input_grad[1]:
            # grad_w[c, i, j] = sum over (b, t, f) of x_padded[b, c, t + i, f + j] * grad[b, c, t, f].
            planes = F.conv2d(_channel_major(x).view(1, c * b, t, f), _channel_major(grad).view(c * b, 1, t, f),
                              None, padding=ctx.padding, groups=c * b)
            grad_w = planes.view(c, b, *planes.shape[-2:]).sum(1, keepdim=True)
        if ctx.has_bias and ctx.needs_input_grad[2]:
            grad_b = grad.sum((0, 2, 3))
        return grad_x, grad_w, grad_b, None


def _channel_major(x: Tensor) -> Tensor:
    """A (B, C, T, F) tensor as a contiguous (C, B * T * F) matrix. For a channels-last tensor the
    product with an identity matrix is the fastest transpose torch has here (2x ``contiguous()``),
    and exact."""
    b, c, t, f = x.shape
    rows = x.permute(0, 2, 3, 1)
    if rows.is_contiguous():
        return torch.mm(torch.eye(c, dtype=x.dtype, device=x.device), rows.reshape(-1, c).t())
    return x.transpose(0, 1).reshape(c, -1)


def depthwise(x: Tensor, weight: Tensor, bias: Tensor | None, padding: tuple[int, int]) -> Tensor:
    """``F.conv2d(x, weight, bias, padding=padding, groups=C)`` with the faster backward above."""
    return _DepthwiseConv.apply(x, weight, bias, padding)


def _prelu(h: Tensor, weight: Tensor) -> Tensor:
    """PReLU of a time-major (B, T, F, C) tensor with one slope, or one slope per channel (the last dim)."""
    return _LastDimPReLU.apply(h.contiguous(), weight)


def _pointwise(h: Tensor, conv: nn.Conv2d) -> Tensor:
    """A 1x1 conv applied to a time-major (B, T, F, C) tensor."""
    return F.linear(h, conv.weight.view(conv.out_channels, conv.in_channels), conv.bias)


class FilterProcess(nn.Module):
    """Filter Process (paper Fig. 2b): 1x1 conv + BN + PReLU; depth-wise 1x3, 3x7, 7x15 convs; grouped
    1x1 fusion of each channel's three outputs + BN + PReLU; residual connection."""

    def __init__(self, channels: int, kernels: Sequence[Sequence[int]]) -> None:
        super().__init__()
        self.kernels = [tuple(int(v) for v in k) for k in kernels]
        for k in self.kernels:
            if len(k) != 2 or k[0] % 2 == 0 or k[1] % 2 == 0:
                raise ValueError(f"depth-wise kernels must be (odd, odd) pairs, got {k}")
        self.pointwise = nn.Conv2d(channels, channels, 1)
        self.pointwise_bn = nn.BatchNorm2d(channels)
        self.pointwise_act = nn.PReLU()
        self.branches = nn.ModuleList(
            nn.Conv2d(channels, channels, k, padding=_same_padding(k), groups=channels) for k in self.kernels)
        n = len(self.kernels)
        self.fusion = nn.Conv2d(n * channels, channels, 1, groups=channels)
        self.fusion_bn = nn.BatchNorm2d(channels)
        self.fusion_act = nn.PReLU()
        self.big_kernel = (max(k[0] for k in self.kernels), max(k[1] for k in self.kernels))

    def folded_depthwise(self) -> tuple[Tensor, Tensor]:
        """The one depth-wise conv equal to the branches followed by the grouped fusion (both linear).

        Returns (weight (C, 1, kh, kw), bias (C,)) with kh x kw the largest kernel; each branch's
        kernel is zero-padded to that size, centred, and weighted by its fusion coefficient.
        """
        c = self.fusion.out_channels
        n = len(self.kernels)
        mix = self.fusion.weight.view(c, n)
        kh, kw = self.big_kernel
        weight = None
        bias = self.fusion.bias
        for i, branch in enumerate(self.branches):
            bh, bw = branch.kernel_size
            ph, pw = (kh - bh) // 2, (kw - bw) // 2
            w = F.pad(branch.weight * mix[:, i].view(c, 1, 1, 1), (pw, pw, ph, ph))
            weight = w if weight is None else weight + w
            bias = bias + mix[:, i] * branch.bias
        return weight, bias

    def forward(self, x: Tensor) -> Tensor:
        """The literal Filter Process on a (B, C, F, T) tensor."""
        y = self.pointwise_act(self.pointwise_bn(self.pointwise(x)))
        b, c, f, t = y.shape
        stacked = torch.stack([branch(y) for branch in self.branches], dim=2)  # (B, C, 3, F, T)
        z = self.fusion(stacked.reshape(b, c * len(self.branches), f, t))  # group c sees its 3 outputs
        return x + self.fusion_act(self.fusion_bn(z))

    def fast(self, h: Tensor) -> Tensor:
        """The folded Filter Process on a time-major (B, T, F, C) tensor."""
        y = _as_btfc(self.pointwise_bn(_as_nchw(_pointwise(h, self.pointwise))))
        y = _as_nchw(_prelu(y, self.pointwise_act.weight))
        weight, bias = self.folded_depthwise()
        kh, kw = self.big_kernel
        # (B, C, T, F) view: the kernel's (freq, time) axes swap.
        z = depthwise(y, weight.transpose(2, 3), bias, (kw // 2, kh // 2))
        return h + _prelu(_as_btfc(self.fusion_bn(z)), self.fusion_act.weight)


class TimeSelfAttention(nn.Module):
    """Multi-head self-attention along time (paper Fig. 2c and its attention equation).

    Per head h: Q_h, K_h (``att_channels`` x F x T) and V_h (C / heads x F x T) from 1x1 convs, each
    followed by PReLU and a normalisation over channels and frequency per frame (``per_bin_norm``: over
    channels at every bin); Q_h and K_h are read as
    (att_channels * F)-dim vectors per frame and softmax(Q_h K_h^T / sqrt(att_channels * F)) V_h is
    taken over frames; the heads are concatenated, projected by a 1x1 conv + PReLU + the same
    normalisation over all channels, and added to the input.
    """

    def __init__(self, channels: int, n_heads: int, att_channels: int, eps: float, per_bin_norm: bool = False) -> None:
        super().__init__()
        if channels % n_heads:
            raise ValueError(f"channels ({channels}) must be divisible by n_heads ({n_heads})")
        self.n_heads = n_heads
        self.per_bin_norm = per_bin_norm
        self.att_channels = att_channels
        self.value_channels = channels // n_heads
        qk = n_heads * att_channels
        self.query = nn.Conv2d(channels, qk, 1)
        self.query_act = HeadPReLU(n_heads, att_channels)
        self.query_norm = GroupFrameNorm(n_heads, att_channels, eps, per_bin_norm)
        self.key = nn.Conv2d(channels, qk, 1)
        self.key_act = HeadPReLU(n_heads, att_channels)
        self.key_norm = GroupFrameNorm(n_heads, att_channels, eps, per_bin_norm)
        self.value = nn.Conv2d(channels, channels, 1)
        self.value_act = HeadPReLU(n_heads, self.value_channels)
        self.value_norm = GroupFrameNorm(n_heads, self.value_channels, eps, per_bin_norm)
        self.project = nn.Conv2d(channels, channels, 1)
        self.project_act = nn.PReLU()
        self.project_norm = GroupFrameNorm(1, channels, eps, per_bin_norm)

    def _heads(self, x: Tensor) -> Tensor:
        """(B, H * c, F, T) -> (B, H, T, c * F): one (c * F)-dim vector per head and frame."""
        b, _, f, t = x.shape
        return x.view(b, self.n_heads, -1, t).transpose(2, 3)

    def forward(self, x: Tensor) -> Tensor:
        """The literal attention on a (B, C, F, T) tensor, head by head as the paper's equation."""
        b, c, f, t = x.shape
        q = self._heads(self.query_norm(self.query_act(self.query(x))))
        k = self._heads(self.key_norm(self.key_act(self.key(x))))
        v = self._heads(self.value_norm(self.value_act(self.value(x))))
        scores = torch.matmul(q, k.transpose(-1, -2)) / (q.shape[-1] ** 0.5)
        att = torch.matmul(torch.softmax(scores, dim=-1), v)
        att = att.transpose(2, 3).reshape(b, c, f, t)  # concatenate the heads (channel = h * C/H + c)
        return x + self.project_norm(self.project_act(self.project(att)))

    def _heads_btfc(self, x: Tensor) -> Tensor:
        """(B, T, F, H * c) -> (B, H, T, F * c); the (F, c) order of a head's vector does not change
        any dot product, so this equals the literal (c, F) order."""
        b, t, f, _ = x.shape
        return x.view(b, t, f, self.n_heads, -1).permute(0, 3, 1, 2, 4).reshape(b, self.n_heads, t, -1)

    def fast(self, h: Tensor) -> Tensor:
        """The same attention on a time-major (B, T, F, C) tensor: one matmul for every head's Q and K,
        one for V, fused group norms and ``F.scaled_dot_product_attention``."""
        b, t, f, c = h.shape
        wqk = torch.cat((self.query.weight, self.key.weight)).flatten(1)
        qk = F.linear(h, wqk, torch.cat((self.query.bias, self.key.bias)))
        slopes = torch.cat((self.query_act.per_channel(), self.key_act.per_channel()))
        qk = _prelu(qk, slopes)
        # Q and K heads all have att_channels channels: one group norm with 2 * heads groups.
        gain = torch.cat((self.query_norm.weight, self.key_norm.weight))
        shift = torch.cat((self.query_norm.bias, self.key_norm.bias))
        nqk = wqk.shape[0]
        qk = _group_norm_btfc(qk, 2 * self.n_heads, gain, shift, self.query_norm.eps, self.per_bin_norm)
        v = _prelu(_pointwise(h, self.value), self.value_act.per_channel())
        v = self.value_norm.fast(v)
        half = nqk // 2
        att = F.scaled_dot_product_attention(self._heads_btfc(qk[..., :half]), self._heads_btfc(qk[..., half:]),
                                             self._heads_btfc(v))
        att = att.view(b, self.n_heads, t, f, -1).permute(0, 2, 3, 1, 4).reshape(b, t, f, c)
        out = self.project_norm.fast(_prelu(_pointwise(att, self.project), self.project_act.weight))
        return h + out


class FilterAttentionBlock(nn.Module):
    """One FA block: Filter Process, Self-Attention, then a channel normalisation."""

    def __init__(self, channels: int, n_heads: int, att_channels: int, kernels: Sequence[Sequence[int]],
                 eps: float, per_bin_norm: bool = False) -> None:
        super().__init__()
        self.filter = FilterProcess(channels, kernels)
        self.attention = TimeSelfAttention(channels, n_heads, att_channels, eps, per_bin_norm)
        self.norm = ChannelNorm(channels, eps)

    def forward(self, x: Tensor) -> Tensor:
        """The literal block on a (B, C, F, T) tensor."""
        return self.norm(self.attention(self.filter(x)))

    def fast(self, h: Tensor) -> Tensor:
        """The block on a time-major (B, T, F, C) tensor."""
        return self.norm.fast(self.attention.fast(self.filter.fast(h)))


class FilterAttentionNet(nn.Module):
    """The paper's 43k-parameter distance network; see the module docstring for the layout.

    ``forward(audio)`` takes raw audio (batch, samples) or (samples,) at 16 kHz, at least ``n_fft``
    samples long, and returns the distance per segment in metres, shape (batch,). Every constructor
    argument is a keyword with the paper's value as default, so a checkpoint can rebuild the model;
    ``front`` (``"project"`` or ``"authors"``) and ``attention_norm`` (``"frame"`` or ``"bin"``) are
    described in the module docstring (the authors' released weights need ``"authors"`` and ``"bin"``).
    Set ``literal = True`` on an instance to run every operation exactly as the paper lists them
    (slower; same function).
    """

    def __init__(self, *, n_fft: int = 512, hop: int = 128, n_bins: int = 256, power: float = 0.5,
                 n_subbands: int = 16, channels: int = 32, n_blocks: int = 4, n_heads: int = 4,
                 att_channels: int = 4, kernels: Sequence[Sequence[int]] = ((1, 3), (3, 7), (7, 15)),
                 gru_hidden: int = 32, eps: float = 1e-5, front: str = "project",
                 attention_norm: str = "frame") -> None:
        super().__init__()
        self.init_args = {"n_fft": n_fft, "hop": hop, "n_bins": n_bins, "power": power, "n_subbands": n_subbands,
                          "channels": channels, "n_blocks": n_blocks, "n_heads": n_heads,
                          "att_channels": att_channels, "kernels": [list(k) for k in kernels],
                          "gru_hidden": gru_hidden, "eps": eps}
        # The two layout options are recorded only when they differ from the defaults, so checkpoints of the
        # project's own layout keep the arguments they always had.
        if front != "project":
            self.init_args["front"] = front
        if attention_norm != "frame":
            self.init_args["attention_norm"] = attention_norm
        if front not in FRONTS:
            raise ValueError(f"front must be one of {', '.join(FRONTS)}, got {front!r}")
        if attention_norm not in ("frame", "bin"):
            raise ValueError(f"attention_norm must be 'frame' or 'bin', got {attention_norm!r}")
        if n_bins % n_subbands:
            raise ValueError(f"n_bins ({n_bins}) must be divisible by n_subbands ({n_subbands})")
        if n_bins > n_fft // 2:
            raise ValueError(f"n_bins ({n_bins}) must be at most n_fft // 2 ({n_fft // 2})")
        self.n_fft, self.hop, self.n_bins, self.power = n_fft, hop, n_bins, power
        self.front, self.attention_norm = front, attention_norm
        self.n_subbands = n_subbands
        self.subband_bins = n_bins // n_subbands
        self.literal = False
        self.register_buffer("window", torch.hann_window(n_fft), persistent=False)
        self.input_conv = nn.Conv2d(4 * n_subbands, channels, 1)
        self.input_bn = nn.BatchNorm2d(channels)
        self.input_act = nn.PReLU()
        self.blocks = nn.ModuleList(
            FilterAttentionBlock(channels, n_heads, att_channels, kernels, eps, attention_norm == "bin")
            for _ in range(n_blocks))
        self.output_conv = nn.Conv2d(channels, 1, 1)
        self.gru = nn.GRU(self.subband_bins, gru_hidden, batch_first=True)
        self.regressor = nn.Linear(gru_hidden, 1)

    def features(self, audio: Tensor) -> Tensor:
        """Raw audio (batch, samples) -> the stacked subband features (batch, 4 * N, F / N, T).

        Channel ``k * N + n`` holds feature k (Re, Im, sin, cos) of subband n, so the stacking is a view.
        """
        x = filter_attention_features(audio, self.window, n_fft=self.n_fft, hop=self.hop, n_bins=self.n_bins,
                                      power=self.power, front=self.front)
        b, _, _, t = x.shape
        return x.reshape(b, 4 * self.n_subbands, self.subband_bins, t)

    def frame_distances(self, audio: Tensor) -> Tensor:
        """Distance per STFT frame (batch, frames) in metres, frames = :func:`~frontends.features.front_frames`
        (1 + samples // hop with the project's front)."""
        audio = check_audio_tensor(audio, self.n_fft)
        x = self.features(audio)
        if self.literal:
            x = self.input_act(self.input_bn(self.input_conv(x)))
            for block in self.blocks:
                x = block(x)
            y = self.output_conv(x).squeeze(1).transpose(1, 2)  # (B, T, F/N): one vector per frame
        else:
            h = x.permute(0, 3, 2, 1).contiguous()  # time-major (B, T, F/N, 4N)
            h = _prelu(_as_btfc(self.input_bn(_as_nchw(_pointwise(h, self.input_conv)))), self.input_act.weight)
            for block in self.blocks:
                h = block.fast(h)
            y = _pointwise(h, self.output_conv).squeeze(-1)  # (B, T, F/N)
        h, _ = self.gru(y)
        return F.relu(self.regressor(h)).squeeze(-1)

    def forward(self, audio: Tensor) -> Tensor:
        """Distance per segment (batch,) in metres: the mean of the frame distances."""
        return self.frame_distances(audio).mean(dim=-1)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
