"""The SeldNet distance baseline of Neri et al. (IEEE/ACM TASLP 2024), adapted to variable-length input.

Features [log power, cos(phase), sin(phase)] of a 512-point STFT with a 256-sample hop (3 x 256 x T,
standardised per segment) -> three conv blocks (3x3 conv without bias, BN, ELU, then max-pool plus
average-pool over frequency by 8, 8 and 2) with 8, 32 and 128 filters -> 128 x 2 values per frame ->
two bidirectional GRU layers of 128 -> per-frame regressor (linear 256->128, ELU, linear 128->1,
ReLU) -> mean over frames. Neri et al. end with a linear layer over a fixed number of frames; the
mean over frames replaces it so any length works. Their optional attention-map branch is left out.

Defaults give 665,641 parameters (the paper's Table II: 649k, 2.6 % fewer).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .features import check_audio_tensor, seldnet_features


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
        self.pools = [int(p) for p in pools]
        self.register_buffer("window", torch.hann_window(n_fft), persistent=False)
        convs, norms = [], []
        in_ch = 3
        for out_ch in filters:
            convs.append(nn.Conv2d(in_ch, out_ch, tuple(kernel), padding="same", bias=False))
            norms.append(nn.BatchNorm2d(out_ch))
            in_ch = out_ch
        self.convs = nn.ModuleList(convs)
        self.norms = nn.ModuleList(norms)
        self.gru = nn.GRU(in_ch * reduced, rnn_hidden, num_layers=rnn_layers, batch_first=True,
                          bidirectional=True)
        self.fc1 = nn.Linear(2 * rnn_hidden, fc_hidden)
        self.fc2 = nn.Linear(fc_hidden, 1)

    def frame_distances(self, audio: Tensor) -> Tensor:
        """Distance per STFT frame (batch, frames) in metres, frames = 1 + samples // hop."""
        audio = check_audio_tensor(audio, self.n_fft)
        x = seldnet_features(audio, self.window, n_fft=self.n_fft, hop=self.hop, n_bins=self.n_bins)
        for conv, norm, pool in zip(self.convs, self.norms, self.pools):
            x = F.elu(norm(conv(x)))
            x = F.max_pool2d(x, (pool, 1)) + F.avg_pool2d(x, (pool, 1))  # pool over frequency only
        b, c, f, t = x.shape
        h, _ = self.gru(x.permute(0, 3, 1, 2).reshape(b, t, c * f))
        return F.relu(self.fc2(F.elu(self.fc1(h)))).squeeze(-1)

    def forward(self, audio: Tensor) -> Tensor:
        """Distance per segment (batch,) in metres: the mean of the frame distances."""
        return self.frame_distances(audio).mean(dim=-1)
