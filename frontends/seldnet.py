"""The SeldNet distance baseline of Neri et al. (IEEE/ACM TASLP 2024), adapted to variable-length input.

Features [log power, cos(phase), sin(phase)] of a 512-point STFT with a 256-sample hop (3 x 256 x T,
standardised per segment) -> three conv blocks (3x3 conv without bias, BN, ELU, then max-pool plus
average-pool over frequency by 8, 8 and 2) with 8, 32 and 128 filters -> 128 x 2 values per frame ->
two bidirectional GRU layers of 128 -> per-frame regressor (linear 256->128, ELU, linear 128->1,
ELU, as Neri et al.; an output ReLU could start dead and never train) -> mean over frames. Neri et
al. end with a linear layer over a fixed number of frames; the mean over frames replaces it so any
length works. Their optional attention-map branch is left out. Front-ends clamp ranges at 0.

Defaults give 665,641 parameters (the paper's Table II: 649k, 2.6 % fewer) and 11.7 M MACs for a
0.2 s segment (13 frames, 0.9 M per frame); the paper's 93.6 M matches about 1.65 s of input under
the same count, so its figure was presumably taken on longer segments.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .features import check_audio_tensor, seldnet_features


class ConvBlock(nn.Module):
    """3x3 conv (no bias) + BN + ELU, then max-pool plus average-pool over frequency by ``pool``."""

    def __init__(self, in_channels: int, out_channels: int, kernel: Sequence[int], pool: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, (int(kernel[0]), int(kernel[1])), padding="same",
                              bias=False)
        self.norm = nn.BatchNorm2d(out_channels)
        self.pool = int(pool)

    def forward(self, x: Tensor) -> Tensor:
        x = F.elu(self.norm(self.conv(x)))
        return F.max_pool2d(x, (self.pool, 1)) + F.avg_pool2d(x, (self.pool, 1))  # (B, C, F, T): frequency only


class SeldNet(nn.Module):
    """Neri et al.'s CRNN distance regressor; ``forward(audio)`` (batch, samples) at 16 kHz -> (batch,) m."""

    def __init__(self, *, n_fft: int = 512, hop: int = 256, n_bins: int = 256,
                 filters: Sequence[int] = (8, 32, 128), pools: Sequence[int] = (8, 8, 2),
                 kernel: Sequence[int] = (3, 3), rnn_hidden: int = 128, rnn_layers: int = 2,
                 fc_hidden: int = 128) -> None:
        super().__init__()
        if len(filters) != len(pools):
            raise ValueError(f"filters {list(filters)} and pools {list(pools)} must have the same length")
        reduced = n_bins
        for p in pools:
            if reduced % p:
                raise ValueError(f"n_bins ({n_bins}) must be divisible by the product of pools {list(pools)}")
            reduced //= p
        self.init_args = {"n_fft": n_fft, "hop": hop, "n_bins": n_bins, "filters": list(filters),
                          "pools": list(pools), "kernel": list(kernel), "rnn_hidden": rnn_hidden,
                          "rnn_layers": rnn_layers, "fc_hidden": fc_hidden}
        self.n_fft, self.hop, self.n_bins = n_fft, hop, n_bins
        self.register_buffer("window", torch.hann_window(n_fft), persistent=False)
        blocks = []
        in_ch = 3
        for out_ch, pool in zip(filters, pools):
            blocks.append(ConvBlock(in_ch, out_ch, kernel, pool))
            in_ch = out_ch
        self.blocks = nn.ModuleList(blocks)
        self.gru = nn.GRU(in_ch * reduced, rnn_hidden, num_layers=rnn_layers, batch_first=True,
                          bidirectional=True)
        self.fc1 = nn.Linear(2 * rnn_hidden, fc_hidden)
        self.fc2 = nn.Linear(fc_hidden, 1)

    def frame_distances(self, audio: Tensor) -> Tensor:
        """Distance per STFT frame (batch, frames) in metres, frames = 1 + samples // hop."""
        audio = check_audio_tensor(audio, self.n_fft)
        x = seldnet_features(audio, self.window, n_fft=self.n_fft, hop=self.hop, n_bins=self.n_bins)
        for block in self.blocks:
            x = block(x)
        b, c, f, t = x.shape
        h, _ = self.gru(x.permute(0, 3, 1, 2).reshape(b, t, c * f))
        return F.elu(self.fc2(F.elu(self.fc1(h)))).squeeze(-1)

    def forward(self, audio: Tensor) -> Tensor:
        """Distance per segment (batch,) in metres: the mean of the frame distances."""
        return self.frame_distances(audio).mean(dim=-1)
