"""STFT input features of the Filter-Attention network (paper Section III-B) and of SeldNet.

Both take raw 16 kHz audio ``(batch, samples)`` and return ``(batch, channels, bins, frames)``
tensors; a frame is one STFT hop (8 ms for the Filter-Attention network).
"""

from __future__ import annotations

import torch
from torch import Tensor

#: Samples below this peak amplitude are treated as silence by :func:`peak_normalise`.
PEAK_EPS = 1e-8
#: The input fronts of the Filter-Attention network (``front`` of :func:`filter_attention_features`).
FRONTS = ("project", "authors")


def peak_normalise(audio: Tensor, eps: float = PEAK_EPS) -> Tensor:
    """Scale each row of ``audio`` (batch, samples) to a peak absolute amplitude of 1.

    Rows whose peak is below ``eps`` are divided by ``eps`` instead (they stay near zero rather
    than turning into NaN); the front-ends reject such segments before they reach the model.
    """
    peak = audio.abs().amax(dim=-1, keepdim=True).clamp_min(eps)
    return audio / peak


def authors_pad(n_fft: int, hop: int) -> int:
    """The reflect padding (samples, each side) the paper authors' code adds before its centred STFT:
    ``(n_fft - hop) // 2``, 192 for 512 / 128."""
    return (n_fft - hop) // 2


def front_frames(samples: int, n_fft: int, hop: int, front: str = "project") -> int:
    """STFT frames of a ``samples``-long segment: ``1 + samples // hop`` with the project's front,
    ``1 + (samples + 2 * authors_pad) // hop`` with the authors' (29 for 3,200 samples, 54 for 6,400)."""
    extra = 2 * authors_pad(n_fft, hop) if front == "authors" else 0
    return 1 + (samples + extra) // hop


def front_signal(audio: Tensor, n_fft: int, hop: int, front: str = "project") -> Tensor:
    """The (batch, samples) audio as the network's STFT sees it before its own centring.

    * ``project``: peak-normalised, ``x / max(max|x|, 1e-8)`` (:func:`peak_normalise`);
    * ``authors``: ``x / (max|x| + 1e-8)``, then reflect-padded by :func:`authors_pad` samples on each
      side (the centred STFT then pads another ``n_fft / 2`` by reflection of the padded signal).
    """
    if front == "project":
        return peak_normalise(audio)
    if front != "authors":
        raise ValueError(f"front must be one of {', '.join(FRONTS)}, got {front!r}")
    x = audio / (audio.abs().amax(dim=-1, keepdim=True) + PEAK_EPS)
    pad = authors_pad(n_fft, hop)
    return torch.nn.functional.pad(x.unsqueeze(1), (pad, pad), mode="reflect").squeeze(1)


def check_audio_tensor(audio: Tensor, n_fft: int) -> Tensor:
    """``audio`` as a float (batch, samples) tensor; ValueError if it is shorter than one STFT frame."""
    if audio.dim() == 1:
        audio = audio.unsqueeze(0)
    if audio.dim() != 2:
        raise ValueError(f"audio must be (samples,) or (batch, samples), got {audio.dim()} dimensions")
    if audio.shape[-1] < n_fft:
        raise ValueError(f"audio must have at least n_fft={n_fft} samples (one STFT frame), "
                         f"got {audio.shape[-1]}")
    if not audio.is_floating_point():
        audio = audio.float()
    return audio


def complex_stft(audio: Tensor, window: Tensor, n_fft: int, hop: int, n_bins: int) -> Tensor:
    """Centred STFT of (batch, samples) audio: complex (batch, n_bins, frames), frames = 1 + samples // hop.

    The Nyquist bin (and any above ``n_bins``) is dropped.
    """
    spec = torch.stft(audio, n_fft=n_fft, hop_length=hop, window=window, center=True, pad_mode="reflect",
                      return_complex=True)
    return spec[:, :n_bins]


def filter_attention_features(audio: Tensor, window: Tensor, n_fft: int = 512, hop: int = 128,
                              n_bins: int = 256, power: float = 0.5, front: str = "project") -> Tensor:
    """The paper's input features X_in = [Re, Im, sin(phase), cos(phase)]: (batch, 4, n_bins, frames).

    The audio goes through :func:`front_signal` (peak normalisation, and for ``front="authors"`` the
    extra reflect padding; frames as :func:`front_frames`), then the centred STFT; the magnitude is
    compressed as |X|^power with the phase kept, so Re and Im are those of |X|^power e^{j phase}. Bins
    of zero magnitude get phase 0 (sin 0, cos 1).
    """
    spec = complex_stft(front_signal(audio, n_fft, hop, front), window, n_fft, hop, n_bins)
    re, im = spec.real, spec.imag
    mag = torch.sqrt(re * re + im * im)
    nonzero = mag > 0
    inv = torch.where(nonzero, 1.0 / mag.clamp_min(1e-30), torch.zeros_like(mag))
    cos = torch.where(nonzero, re * inv, torch.ones_like(mag))
    sin = im * inv
    compressed = mag.pow(power)
    return torch.stack((compressed * cos, compressed * sin, sin, cos), dim=1)


def seldnet_features(audio: Tensor, window: Tensor, n_fft: int = 512, hop: int = 256, n_bins: int = 256,
                     log_eps: float = 1e-7) -> Tensor:
    """SeldNet's features [log power, cos(phase), sin(phase)]: (batch, 3, n_bins, frames).

    Each feature map is standardised over frequency and time per segment and channel, as Neri et
    al. do before the convolutions, so the segment's level does not matter.
    """
    spec = complex_stft(audio, window, n_fft, hop, n_bins)
    re, im = spec.real, spec.imag
    power = re * re + im * im
    phase = torch.atan2(im, re)
    x = torch.stack((torch.log(power + log_eps), torch.cos(phase), torch.sin(phase)), dim=1)
    mean = x.mean(dim=(2, 3), keepdim=True)
    std = x.std(dim=(2, 3), unbiased=False, keepdim=True).clamp_min(1e-6)
    return (x - mean) / std
