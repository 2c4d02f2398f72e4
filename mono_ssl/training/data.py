"""Training data: the data sets by name, the per-epoch segment draw and the DataLoaders that feed the loop.

The simulated data sets are generated on the fly, deterministically from ``(seed, split, index, epoch)``,
so a batch is a pure function of the epoch and its place in the epoch: a run resumed at batch ``b`` of
epoch ``e`` (:meth:`EpochSubsetSampler.set_epoch` with ``skip``) sees what an unbroken run would have.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np

from mono_ssl.errors import ConfigError, UserError


class SyntheticDistanceDataset:
    """A cheap stand-in data set for smoke tests: (audio float32 (n,), distance float32 ()) pairs.

    A 0.1 s-period linear chirp (0-8 kHz, 16 kHz) arrives at delay d/c with amplitude 1/d on top of a fixed
    diffuse tail, so the direct-to-reverberant ratio and the delay carry the distance ``d`` in
    [0.3, 5] m. Deterministic from ``(seed, split, index)``; not a room simulation.
    """

    fs = 16000
    _SPLIT_SEED = {"train": 0, "val": 1, "test": 2}

    def __init__(self, split: str = "train", segment_seconds: float = 0.2, length: int | None = None,
                 seed: int = 0) -> None:
        if split not in self._SPLIT_SEED:
            raise ConfigError(f"split must be one of train, val, test; got {split!r}")
        self.split = split
        self.n = int(round(segment_seconds * self.fs))
        self.length = int(length) if length is not None else 2000
        self.seed = seed
        t = np.arange(int(0.1 * self.fs)) / self.fs
        self._chirp = np.sin(np.pi * 8000 / 0.1 * t**2)

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> tuple[Any, Any]:
        import torch

        if not 0 <= index < self.length:
            raise IndexError(index)
        rng = np.random.default_rng([self.seed, self._SPLIT_SEED[self.split], int(index)])
        d = rng.uniform(0.3, 5.0)
        delay = int(round(d / 343.0 * self.fs))
        rir = np.zeros(2400)
        rir[delay] = 1.0 / d
        tail = np.arange(delay + 8, rir.size)
        rir[tail] += 0.05 * rng.standard_normal(tail.size) * np.exp(-(tail - delay) / 1200)
        source = np.tile(self._chirp, int(np.ceil((self.n + rir.size) / self._chirp.size)) + 1)
        offset = int(rng.integers(0, self._chirp.size))
        audio = np.convolve(source[offset:offset + self.n + rir.size], rir)[rir.size:rir.size + self.n]
        return torch.from_numpy(audio.astype(np.float32)), torch.tensor(d, dtype=torch.float32)


def make_dataset(name: str, split: str, segment_seconds: float, length: int | None,
                 calibrate_t60: Any, seed: int = 0, cache_mb: float = 0.0, teacher_view: str | None = None,
                 view: str | None = None) -> Any:
    """The torch Dataset of split ``split`` of data set ``name`` (``synthetic`` or a mono_ssl.sim data set);
    ``teacher_view``, ``view``: as :class:`mono_ssl.sim.DistanceDataset` (a simulated data set only)."""
    if name == "synthetic":
        if teacher_view is not None or view is not None:
            raise ConfigError("the synthetic data set has no loudspeaker directivity: teachers_hear "
                              "'omnidirectional' needs a simulated data set with directional loudspeakers")
        return SyntheticDistanceDataset(split, segment_seconds, length, seed)
    try:
        from mono_ssl import sim
    except ImportError as exc:
        raise UserError(f"the simulator (mono_ssl.sim) is not available: {exc}") from None
    spec = sim.load_dataset_spec(name)
    return sim.DistanceDataset(spec, split=split, segment_seconds=segment_seconds, length=length,
                               calibrate_t60=calibrate_t60, cache_mb=cache_mb, teacher_view=teacher_view, view=view)


class EpochIndexed:
    """Wraps a data set so that items are addressed as ``(epoch, index)``.

    The simulated data sets draw crops per epoch (``set_epoch``); persistent DataLoader workers hold their
    own copy of the data set, which a ``set_epoch`` in the main process never reaches. Passing the epoch with
    every index keeps persistent workers (no re-fork per epoch) and per-epoch crops.
    """

    def __init__(self, dataset: Any) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: tuple[int, int]) -> Any:
        epoch, index = key
        if hasattr(self.dataset, "set_epoch") and getattr(self.dataset, "epoch", None) != epoch:
            self.dataset.set_epoch(epoch)
        return self.dataset[index]


class EpochSubsetSampler:
    """Per epoch, a fresh random draw of ``per_epoch`` indices out of ``n_total``, sharded over ranks.

    The draw depends only on ``(seed, epoch)``, so every rank sees the same permutation and takes every
    ``world``-th index starting at ``rank``; resuming at epoch ``e`` draws what an unbroken run would have.
    Indices are drawn without replacement while ``per_epoch <= n_total``. ``set_epoch(e, skip=k)`` leaves
    out the first ``k`` indices of this rank's share (a run resumed after ``b`` global batches of ``B``
    segments on ``W`` ranks skips ``b B / W``: the global draw's first ``b B`` indices, whatever ``W`` was).
    """

    def __init__(self, n_total: int, per_epoch: int, seed: int = 0, rank: int = 0, world: int = 1) -> None:
        self.n_total, self.per_epoch, self.seed = int(n_total), int(per_epoch), int(seed)
        self.rank, self.world = int(rank), int(world)
        self.epoch = 0
        self.skip = 0

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        if not 0 <= skip <= self.share():
            raise ValueError(f"skip must be between 0 and this rank's {self.share()} indices, got {skip}")
        self.epoch, self.skip = int(epoch), int(skip)

    def share(self) -> int:
        """This rank's indices per epoch (before any ``skip``)."""
        return len(range(self.rank, self.per_epoch, self.world))

    def indices(self) -> np.ndarray:
        rng = np.random.default_rng([self.seed, self.epoch])
        if self.per_epoch <= self.n_total:
            draw = rng.choice(self.n_total, size=self.per_epoch, replace=False)
        else:
            draw = rng.integers(0, self.n_total, size=self.per_epoch)
        return draw[self.rank::self.world][self.skip:]

    def __iter__(self) -> Iterator[tuple[int, int]]:
        """``(epoch, index)`` pairs, for a data set wrapped in :class:`EpochIndexed`."""
        return ((self.epoch, i) for i in self.indices().tolist())

    def __len__(self) -> int:
        return self.share() - self.skip


def _worker_init(_: int) -> None:
    import torch

    torch.set_num_threads(1)


def make_loader(dataset: Any, batch_size: int, *, sampler: Any = None, num_workers: int = 0,
                prefetch_factor: int = 4, drop_last: bool = False, pin_memory: bool = False) -> Any:
    """A DataLoader that keeps up: persistent workers, prefetching, one thread per worker."""
    from torch.utils.data import DataLoader

    kwargs: dict[str, Any] = {}
    if num_workers > 0:
        kwargs = {"persistent_workers": True, "prefetch_factor": prefetch_factor, "worker_init_fn": _worker_init}
    return DataLoader(dataset, batch_size=batch_size, sampler=sampler, shuffle=False, num_workers=num_workers,
                      drop_last=drop_last, pin_memory=pin_memory, **kwargs)
