"""Training of the neural range front-ends (paper Section III-B) on CPU, one GPU, or several with torchrun.

The paper's recipe is the default of every key (``configs/train/paper.yaml``): MSE loss, Adam at 1e-3,
batch 84, the learning rate times 0.8 after 10 epochs without improvement of the validation loss,
gradient-norm clipping at 5, 200 epochs of 8,000 random 0.2 s segments. Each epoch draws a fresh random
subset of the training split (the simulated data sets are generated on the fly, deterministically from
their index), so a long split is seen without repetition.

Checkpoints ``last.pt`` (every epoch) and ``best.pt`` (lowest validation MAE) are written atomically
(temporary file, then rename) and hold what :mod:`frontends.checkpoint` needs to rebuild the model plus
the optimiser and scheduler state, the epoch, the history and the package versions; ``resume`` continues
from ``last.pt``. After training, :func:`finalize` fits the sigma calibration on validation errors and
measures the test-split metrics into ``best.pt``.

Under ``torchrun`` (``WORLD_SIZE`` > 1) each process trains on its share of every batch with
DistributedDataParallel (gloo on CPU, NCCL on GPU); ``batch_size`` is the global batch.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .config import Param, load_config, non_negative, parse_params, positive
from .errors import ConfigError, UserError


def _calibrate_ok(value: Any) -> bool:
    return value is None or isinstance(value, bool) or value == "mix"


#: Every key of a training config, with the paper's recipe as the defaults.
TRAIN_PARAMS: dict[str, Param] = {
    "model": Param("filter_attention", "str", "network: filter_attention (the paper's) or seldnet (Neri et al.)",
                   choices=("filter_attention", "seldnet")),
    "model_args": Param({}, "mapping", "constructor arguments of the network (empty: the paper's sizes)"),
    "dataset": Param("sim1", "str", "data set name for mono_ssl.sim.load_dataset_spec (sim1..sim4), or synthetic"),
    "calibrate_t60": Param(False, "any", "RIR mode: false (faithful FRAM-RIR), true (T60-calibrated) or mix",
                           check=_calibrate_ok, check_doc="false, true, null or 'mix'", nullable=True),
    "segment_seconds": Param(0.2, "float", "length of a training segment (s)", check=positive, check_doc="> 0"),
    "epochs": Param(200, "int", "number of epochs", check=positive, check_doc="> 0"),
    "epoch_samples": Param(8000, "int", "segments drawn per epoch", check=positive, check_doc="> 0"),
    "val_samples": Param(None, "int", "validation segments, drawn once from the split (null: all of it)",
                         check=positive, check_doc="> 0", nullable=True),
    "test_samples": Param(1000, "int", "test segments, drawn once from the split, measured after training (0: skip)",
                          check=non_negative, check_doc=">= 0"),
    "test_datasets": Param(None, "any", "data sets whose test splits are measured after training (null: the "
                           "training data set)", nullable=True,
                           check=lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v) and v,
                           check_doc="a non-empty list of data-set names"),
    "batch_size": Param(84, "int", "global batch size (segments)", check=positive, check_doc="> 0"),
    "eval_batch_size": Param(256, "int", "batch size for validation and testing", check=positive, check_doc="> 0"),
    "lr": Param(1e-3, "float", "Adam learning rate", check=positive, check_doc="> 0"),
    "lr_factor": Param(0.8, "float", "ReduceLROnPlateau factor", check=lambda v: 0 < v < 1,
                       check_doc="in (0, 1)"),
    "lr_patience": Param(10, "int", "epochs without validation improvement before the LR drops",
                         check=non_negative, check_doc=">= 0"),
    "grad_clip": Param(5.0, "float", "gradient-norm clipping threshold (0: off)", check=non_negative,
                       check_doc=">= 0"),
    "num_workers": Param(2, "int", "DataLoader worker processes per training process", check=non_negative,
                         check_doc=">= 0"),
    "prefetch_factor": Param(4, "int", "batches each worker prepares ahead", check=positive, check_doc="> 0"),
    "data_cache_mb": Param(512, "float", "MiB of rendered room responses each process (and worker) keeps, so "
                                         "a segment drawn again skips its RIR render (0: off)",
                           check=non_negative, check_doc=">= 0"),
    "threads": Param(0, "int", "torch intra-op threads of the training process (0: torch's default)",
                     check=non_negative, check_doc=">= 0"),
    "omp_wait_policy": Param(None, "str", "OpenMP's OMP_WAIT_POLICY for the training process: 'active' (idle "
                                          "threads spin: fastest with 2 threads on an otherwise idle machine), "
                                          "'passive', or null (leave the environment as it is)",
                             check=lambda v: v in ("active", "passive"), check_doc="'active' or 'passive'",
                             nullable=True),
    "compile": Param(False, "bool", "wrap the model in torch.compile for the training step"),
    "seed": Param(0, "int", "seed of the weights and of the per-epoch segment draw"),
    "max_minutes": Param(None, "float", "training time budget: no epoch starts that would overrun it (null: none)",
                         check=positive, check_doc="> 0", nullable=True),
    "sigma_min": Param(0.02, "float", "floor of the calibrated sigma (m)", check=positive, check_doc="> 0"),
    "notes": Param("", "str", "free text kept with the checkpoint (why this recipe)"),
}


def parse_train_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """Validate a training config (every key read, defaults filled in)."""
    cfg = parse_params(TRAIN_PARAMS, config, owner="the training config", ignore=())
    cfg["model_args"] = _plain(cfg["model_args"])
    return cfg


def load_train_config(path: str | Path) -> dict[str, Any]:
    """Read and validate a training config file (a name like ``cpu`` means ``configs/train/cpu.yaml``)."""
    from .paths import find_config

    return parse_train_config(load_config(find_config(path, "train")))


def _plain(value: Any) -> Any:
    """ConfigMaps and tuples as plain dicts and lists (checkpoints are loaded with weights_only=True)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


# ------------------------------------------------------------------------------------- models / data

#: Config name of each network -> its class name in :data:`frontends.checkpoint.MODEL_CLASSES`.
MODEL_CLASS_NAMES = {"filter_attention": "FilterAttentionNet", "seldnet": "SeldNet"}


def model_class(name: str) -> type:
    """The network class trained as ``model: name`` (``filter_attention`` or ``seldnet``)."""
    from frontends.checkpoint import MODEL_CLASSES

    if name not in MODEL_CLASS_NAMES:
        raise ConfigError(f"unknown model {name!r}; choices: {', '.join(MODEL_CLASS_NAMES)}")
    return MODEL_CLASSES[MODEL_CLASS_NAMES[name]]


def build_network(name: str, model_args: Mapping[str, Any]) -> Any:
    """Instantiate the network ``name`` with ``model_args``; a bad argument is a ConfigError."""
    cls = model_class(name)
    try:
        return cls(**dict(model_args))
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"model_args {dict(model_args)!r} do not fit model {name!r}: {exc}") from None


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
                 calibrate_t60: Any, seed: int = 0, cache_mb: float = 0.0) -> Any:
    """The torch Dataset of split ``split`` of data set ``name`` (``synthetic`` or a mono_ssl.sim data set)."""
    if name == "synthetic":
        return SyntheticDistanceDataset(split, segment_seconds, length, seed)
    try:
        from . import sim
    except ImportError as exc:
        raise UserError(f"the simulator (mono_ssl.sim) is not available: {exc}") from None
    spec = sim.load_dataset_spec(name)
    return sim.DistanceDataset(spec, split=split, segment_seconds=segment_seconds, length=length,
                               calibrate_t60=calibrate_t60, cache_mb=cache_mb)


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
    Indices are drawn without replacement while ``per_epoch <= n_total``.
    """

    def __init__(self, n_total: int, per_epoch: int, seed: int = 0, rank: int = 0, world: int = 1) -> None:
        self.n_total, self.per_epoch, self.seed = int(n_total), int(per_epoch), int(seed)
        self.rank, self.world = int(rank), int(world)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def indices(self) -> np.ndarray:
        rng = np.random.default_rng([self.seed, self.epoch])
        if self.per_epoch <= self.n_total:
            draw = rng.choice(self.n_total, size=self.per_epoch, replace=False)
        else:
            draw = rng.integers(0, self.n_total, size=self.per_epoch)
        return draw[self.rank::self.world]

    def __iter__(self) -> Iterator[tuple[int, int]]:
        """``(epoch, index)`` pairs, for a data set wrapped in :class:`EpochIndexed`."""
        return ((self.epoch, i) for i in self.indices().tolist())

    def __len__(self) -> int:
        return len(range(self.rank, self.per_epoch, self.world))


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


# -------------------------------------------------------------------------------------- distributed


@dataclass(frozen=True)
class DistContext:
    """This process's place in a (possibly single-process) run."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world > 1


def init_distributed(device: str) -> DistContext:
    """Join the torchrun process group when ``WORLD_SIZE`` > 1 (gloo on CPU, NCCL on CUDA)."""
    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistContext()
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
    return DistContext(rank=dist.get_rank(), world=dist.get_world_size(),
                       local_rank=int(os.environ.get("LOCAL_RANK", "0")))


def _all_reduce_sum(values: list[float], ctx: DistContext) -> list[float]:
    if not ctx.active:
        return values
    import torch
    import torch.distributed as dist

    t = torch.tensor(values, dtype=torch.float64)
    dist.all_reduce(t)
    return t.tolist()


def _all_reduce_max(value: float, ctx: DistContext) -> float:
    if not ctx.active:
        return value
    import torch
    import torch.distributed as dist

    t = torch.tensor([value], dtype=torch.float64)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return float(t.item())


def _barrier(ctx: DistContext) -> None:
    if ctx.active:
        import torch.distributed as dist

        dist.barrier()


# -------------------------------------------------------------------------------------- checkpoints


def machine_description() -> str:
    """A one-line description of this machine (CPU count and model, or the GPU)."""
    import torch

    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    text = f"{os.cpu_count()} CPU cores ({cpu}), {platform.system()} {platform.release()}"
    if torch.cuda.is_available():
        text += f", GPU {torch.cuda.get_device_name(0)}"
    return text


def save_checkpoint_atomic(path: str | Path, model: Any, extra: Mapping[str, Any]) -> Path:
    """Write a checkpoint of ``model`` with ``extra`` entries to ``path`` atomically.

    :func:`frontends.checkpoint.save_checkpoint` writes a temporary file in the same directory and renames
    it into place, so a reader (or a crash) never sees a half-written checkpoint. The learning-rate
    scheduler's state travels inside the ``optimizer`` entry (``{"adam": ..., "scheduler": ...}``) because
    the checkpoint format has no key of its own for it.
    """
    from frontends.checkpoint import save_checkpoint

    return save_checkpoint(path, model, extra=dict(extra))


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load and validate a checkpoint dict (weights_only); a missing or foreign file is a UserError."""
    from frontends.checkpoint import load_checkpoint

    return load_checkpoint(path)


def network_from_checkpoint(ckpt: Mapping[str, Any], source: str = "<checkpoint>") -> Any:
    """Rebuild the network of a checkpoint dict, weights loaded, in eval mode."""
    from frontends.checkpoint import build_model

    return build_model(ckpt, source)


# ----------------------------------------------------------------------------------------- training


@dataclass
class TrainResult:
    """What a training run produced: the checkpoint paths, the per-epoch history and the trained network."""

    out_dir: Path
    last: Path
    best: Path
    history: list[dict[str, Any]]
    model: Any = field(repr=False, default=None)
    stopped_early: bool = False


def resolve_device(device: str | None) -> str:
    """``cpu``, ``cuda`` or ``cuda:N``; ``None``/``auto`` picks CUDA when present. CUDA asked for but absent is
    a UserError."""
    import torch

    if device in (None, "auto"):
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"--device {device}: CUDA is not available on this machine")
    if device != "cpu" and not device.startswith("cuda"):
        raise UserError(f"--device must be cpu or cuda, got {device!r}")
    return device


@contextlib.contextmanager
def _eval_mode(model: Any) -> Iterator[None]:
    was_training = model.training
    model.eval()
    try:
        yield
    finally:
        model.train(was_training)


def predict(model: Any, loader: Any, device: str = "cpu") -> tuple[np.ndarray, np.ndarray]:
    """Predicted and true distances (m) of every sample of ``loader``, in loader order."""
    import torch

    preds, truths = [], []
    with _eval_mode(model), torch.inference_mode():
        for audio, dist in loader:
            out = model(audio.to(device, non_blocking=True))
            preds.append(out.reshape(audio.shape[0], -1).mean(dim=1).float().cpu().numpy())
            truths.append(dist.reshape(-1).float().numpy())
    if not preds:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(preds).astype(float), np.concatenate(truths).astype(float)


def _validate(model: Any, loader: Any, device: str, ctx: DistContext) -> tuple[float, float, int]:
    pred, truth = predict(model, loader, device)
    err = pred - truth
    s_abs, s_sq, n = _all_reduce_sum([float(np.abs(err).sum()), float((err**2).sum()), float(err.size)], ctx)
    n = max(int(n), 1)
    return s_abs / n, s_sq / n, n


def _progress(total: int, desc: str, enabled: bool) -> Any:
    from tqdm import tqdm

    tty = sys.stderr.isatty()
    return tqdm(total=total, desc=desc, disable=not enabled, dynamic_ncols=True, leave=False,
                mininterval=0.5 if tty else 30.0, file=sys.stderr)


def apply_omp_wait_policy(policy: str | None) -> None:
    """Set ``OMP_WAIT_POLICY`` to ``policy`` (``active``/``passive``; None: leave it). OpenMP reads it once,
    when torch loads, so it is set only while torch is not loaded yet, else a warning says it had no effect."""
    if policy is None or os.environ.get("OMP_WAIT_POLICY", "").lower() == policy:
        return
    if "torch" in sys.modules:
        warnings.warn(f"omp_wait_policy {policy!r} has no effect: torch is already loaded with OMP_WAIT_POLICY="
                      f"{os.environ.get('OMP_WAIT_POLICY', 'unset')}; set it in the environment before starting "
                      f"Python", stacklevel=3)
        return
    os.environ["OMP_WAIT_POLICY"] = policy.upper()


def train(config: Mapping[str, Any], out_dir: str | Path, *, resume: bool = False, device: str | None = None,
          epochs: int | None = None, progress: bool = True, finalize_after: bool = True,
          log: Callable[[str], None] | None = None) -> TrainResult:
    """Train the network of ``config`` (a mapping of :data:`TRAIN_PARAMS` keys) into ``out_dir``.

    ``epochs`` overrides the config's epoch count (the total, also when resuming). With ``resume`` the run
    continues from ``out_dir/last.pt`` (same config required for the network). ``finalize_after`` runs
    :func:`finalize` on the best checkpoint at the end (sigma calibration and test metrics).
    """
    cfg = parse_train_config(config)
    apply_omp_wait_policy(cfg["omp_wait_policy"])
    import torch

    if epochs is not None:
        if epochs <= 0:
            raise UserError(f"--epochs must be > 0, got {epochs}")
        cfg["epochs"] = int(epochs)
    device = resolve_device(device)
    ctx = init_distributed(device)
    if device == "cuda" and ctx.active:
        device = f"cuda:{ctx.local_rank}"
    if device.startswith("cuda"):
        torch.cuda.set_device(torch.device(device))
    say = log if log is not None else (lambda msg: print(msg, file=sys.stderr, flush=True))
    if not ctx.is_main:
        say = lambda msg: None  # noqa: E731
    if cfg["threads"] > 0:
        torch.set_num_threads(cfg["threads"])
    if cfg["batch_size"] % ctx.world:
        raise ConfigError(f"batch_size {cfg['batch_size']} must be divisible by the {ctx.world} processes")
    out = Path(out_dir)
    last_path, best_path = out / "last.pt", out / "best.pt"
    if ctx.is_main:
        out.mkdir(parents=True, exist_ok=True)

    torch.manual_seed(cfg["seed"])
    model = build_network(cfg["model"], cfg["model_args"]).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg["lr"])
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(optimizer, mode="min", factor=cfg["lr_factor"],
                                                           patience=cfg["lr_patience"])
    history: list[dict[str, Any]] = []
    start_epoch = 1
    best_mae = math.inf
    if resume:
        if not last_path.is_file():
            raise UserError(f"--resume: no checkpoint to resume from at {last_path}")
        ckpt = read_checkpoint(last_path)
        if ckpt.get("train_config", {}).get("model") not in (None, cfg["model"]):
            raise UserError(f"--resume: {last_path} trained model {ckpt['train_config']['model']!r}, "
                            f"the config asks for {cfg['model']!r}")
        model.load_state_dict(ckpt["state_dict"])
        state = ckpt.get("optimizer") or {}
        if "adam" in state:
            optimizer.load_state_dict(state["adam"])
        if "scheduler" in state:
            scheduler.load_state_dict(state["scheduler"])
        history = list(ckpt.get("history") or [])
        start_epoch = int(ckpt.get("epoch", 0)) + 1
        best_mae = min((h["val_mae"] for h in history), default=math.inf)
        say(f"resuming {last_path} after epoch {start_epoch - 1} (best validation MAE {best_mae:.4f} m)")

    train_set = make_dataset(cfg["dataset"], "train", cfg["segment_seconds"], None, cfg["calibrate_t60"],
                             cfg["seed"], cfg["data_cache_mb"])
    val_set = make_dataset(cfg["dataset"], "val", cfg["segment_seconds"], cfg["val_samples"],
                           cfg["calibrate_t60"], cfg["seed"], cfg["data_cache_mb"])
    from torch.utils.data import Subset

    val_shard = Subset(val_set, range(ctx.rank, len(val_set), ctx.world))
    per_rank_batch = cfg["batch_size"] // ctx.world
    sampler = EpochSubsetSampler(len(train_set), cfg["epoch_samples"], cfg["seed"], ctx.rank, ctx.world)
    pin = device.startswith("cuda")
    train_loader = make_loader(EpochIndexed(train_set), per_rank_batch, sampler=sampler,
                               num_workers=cfg["num_workers"], prefetch_factor=cfg["prefetch_factor"],
                               drop_last=True, pin_memory=pin)
    val_loader = make_loader(val_shard, cfg["eval_batch_size"], num_workers=min(cfg["num_workers"], 1),
                             prefetch_factor=cfg["prefetch_factor"], pin_memory=pin)
    if len(sampler) < per_rank_batch:
        raise ConfigError(f"epoch_samples {cfg['epoch_samples']} is smaller than one batch of "
                          f"{cfg['batch_size']}")

    net = model
    if ctx.active:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model, device_ids=[torch.device(device).index] if pin else None)
    step_net = torch.compile(net) if cfg["compile"] else net
    loss_fn = torch.nn.MSELoss()
    say(f"training {cfg['model']} on {cfg['dataset']} ({len(train_set)} training segments, {len(val_set)} "
        f"validation) on {device} x{ctx.world}: epochs {start_epoch}..{cfg['epochs']}, "
        f"{cfg['epoch_samples']} segments/epoch, batch {cfg['batch_size']}")

    trained_seconds = sum(h.get("seconds", 0.0) for h in history)
    stopped_early = False
    for epoch in range(start_epoch, cfg["epochs"] + 1):
        # Stop before an epoch that would overrun the budget (judged by the last epoch's duration), so a run
        # sized to end by a deadline does.
        expected = history[-1]["seconds"] if history else 0.0
        if cfg["max_minutes"] is not None and trained_seconds + expected > 60 * cfg["max_minutes"]:
            stopped_early = True
            say(f"stopping after {trained_seconds / 60:.1f} min: another epoch (~{expected / 60:.1f} min) would "
                f"overrun the training budget of {cfg['max_minutes']} min")
            break
        sampler.set_epoch(epoch)
        net.train()
        t0 = time.perf_counter()
        loss_sum, n_seen = 0.0, 0
        bar = _progress(len(train_loader), f"epoch {epoch}/{cfg['epochs']}", progress and ctx.is_main)
        for audio, dist in train_loader:
            audio = audio.to(device, non_blocking=True)
            target = dist.to(device, non_blocking=True).reshape(-1)
            optimizer.zero_grad(set_to_none=True)
            pred = step_net(audio).reshape(audio.shape[0], -1).mean(dim=1)
            loss = loss_fn(pred, target)
            if not torch.isfinite(loss):
                raise UserError(f"epoch {epoch}: the training loss became {loss.item()}; lower lr "
                                f"(now {optimizer.param_groups[0]['lr']:g}) or check the data")
            loss.backward()
            if cfg["grad_clip"] > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg["grad_clip"])
            optimizer.step()
            loss_sum += float(loss.detach()) * audio.shape[0]
            n_seen += audio.shape[0]
            bar.update(1)
            bar.set_postfix(loss=f"{loss_sum / n_seen:.4f}", lr=f"{optimizer.param_groups[0]['lr']:.2e}",
                            refresh=False)
        bar.close()
        train_seconds = _all_reduce_max(time.perf_counter() - t0, ctx)
        loss_total, n_total = _all_reduce_sum([loss_sum, float(n_seen)], ctx)
        val_mae, val_mse, n_val = _validate(model, val_loader, device, ctx)
        lr_used = optimizer.param_groups[0]["lr"]
        scheduler.step(val_mse)
        # Every rank must take the same stop decision (max_minutes), so they share the slowest time.
        seconds = _all_reduce_max(time.perf_counter() - t0, ctx)
        trained_seconds += seconds
        row = {"epoch": epoch, "train_loss": loss_total / max(n_total, 1), "val_mse": val_mse, "val_mae": val_mae,
               "lr": lr_used, "seconds": seconds, "samples_per_s": n_total / max(train_seconds, 1e-9),
               "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        history.append(row)
        improved = val_mae < best_mae
        best_mae = min(best_mae, val_mae)
        say(f"epoch {epoch:>4}/{cfg['epochs']}  train loss {row['train_loss']:.4f} m²  val MAE {val_mae:.4f} m  "
            f"val MSE {val_mse:.4f} m²  lr {lr_used:.2e}  {row['samples_per_s']:.0f} samples/s  "
            f"{seconds:.0f} s{'  *best*' if improved else ''}")
        if ctx.is_main:
            extra = {"optimizer": {"adam": optimizer.state_dict(), "scheduler": scheduler.state_dict()},
                     "epoch": epoch,
                     "history": history, "train_config": cfg,
                     "sigma_calibration": None, "metrics": {"val_mae": val_mae, "val_mse": val_mse,
                                                            "val_samples": n_val}}
            save_checkpoint_atomic(last_path, model, extra)
            if improved:
                save_checkpoint_atomic(best_path, model, extra)
        _barrier(ctx)

    result = TrainResult(out, last_path, best_path, history, model, stopped_early)
    if finalize_after and ctx.is_main and best_path.is_file():
        finalize(best_path, device=device, log=say, progress=progress)
    _barrier(ctx)
    return result


# ----------------------------------------------------------------------------------------- finalise


def evaluate_network(model: Any, cfg: Mapping[str, Any], dataset: str, split: str, limit: int | None,
                     device: str = "cpu", num_workers: int = 0, calibrate_t60: Any = "config") -> tuple[Any, Any]:
    """Predictions and truths (m) of ``model`` on the first ``limit`` segments of ``split`` of ``dataset``.

    ``calibrate_t60="config"`` uses the training config's RIR mode.
    """
    from torch.utils.data import Subset

    mode = cfg.get("calibrate_t60", False) if calibrate_t60 == "config" else calibrate_t60
    data = make_dataset(dataset, split, cfg.get("segment_seconds", 0.2), limit, mode, cfg.get("seed", 0))
    if limit is not None and len(data) > limit:
        data = Subset(data, range(limit))
    loader = make_loader(data, int(cfg.get("eval_batch_size", 256)), num_workers=num_workers)
    return predict(model, loader, device)


def finalize(checkpoint: str | Path, *, device: str = "cpu", log: Callable[[str], None] | None = None,
             progress: bool = True, test_datasets: tuple[str, ...] | None = None,
             test_samples: int | None = None) -> dict[str, Any]:
    """Fit the sigma calibration of ``checkpoint`` on its validation split and measure its test metrics.

    The calibration (:func:`mono_ssl.evaluation.fit_sigma_calibration` on the validation predictions) and the
    test-split metrics (of the training data set, or each of ``test_datasets``) are written back into the
    checkpoint (atomically). Returns the metrics dict stored there.
    """
    say = log if log is not None else (lambda msg: print(msg, file=sys.stderr, flush=True))
    ckpt = read_checkpoint(checkpoint)
    cfg = dict(ckpt.get("train_config") or {})
    if not cfg:
        raise UserError(f"{checkpoint} has no train_config: cannot tell which validation data to calibrate on")
    model = network_from_checkpoint(ckpt).to(device)
    calibration, metrics = calibrate_and_measure(model, cfg, dict(ckpt.get("metrics") or {}), device=device, say=say,
                                                 test_datasets=test_datasets, test_samples=test_samples)
    extra = {k: v for k, v in ckpt.items() if k not in ("format", "version", "model_class", "model_args",
                                                           "state_dict")}
    extra["sigma_calibration"] = calibration.to_dict()
    extra["metrics"] = metrics
    save_checkpoint_atomic(checkpoint, model.cpu(), extra)
    return metrics


def calibrate_and_measure(model: Any, cfg: Mapping[str, Any], metrics: dict[str, Any], *, device: str = "cpu",
                          say: Callable[[str], None] = print, test_datasets: tuple[str, ...] | None = None,
                          test_samples: int | None = None) -> tuple[Any, dict[str, Any]]:
    """The sigma calibration of :func:`finalize` and its test metrics, for ``model`` and the data keys of ``cfg``.

    Predictions on the first ``val_samples`` segments of the ``val`` split of ``cfg["dataset"]`` (RIR mode
    ``calibrate_t60``) fit ``sigma(d) = max(sigma_min, a + b d)`` by maximum likelihood
    (:func:`mono_ssl.evaluation.fit_sigma_calibration`); then ``test_samples`` segments of the ``test`` split of
    each of ``test_datasets`` (default ``cfg["test_datasets"]``, else the data set) are measured with it.
    Returns the calibration and ``metrics`` with ``val`` and ``test`` entries filled in.
    """
    from .evaluation import distance_metrics, fit_sigma_calibration

    workers = min(int(cfg.get("num_workers", 0)), 2)
    val_pred, val_truth = evaluate_network(model, cfg, cfg["dataset"], "val", cfg.get("val_samples"), device,
                                           workers)
    calibration = fit_sigma_calibration(val_pred, val_truth, min_sigma=float(cfg.get("sigma_min", 0.02)))
    val = distance_metrics(val_pred, val_truth, calibration.sigma(val_pred))
    metrics["val"] = {cfg["dataset"]: val.summary()}
    say(f"sigma calibration on {val.n} validation segments: sigma = max({calibration.min:.3f}, "
        f"{calibration.intercept:.4f} + {calibration.slope:.4f} d) m; validation MAE {val.mae:.4f} m")
    n_test = int(cfg.get("test_samples", 1000)) if test_samples is None else int(test_samples)
    metrics.setdefault("test", {})
    if n_test > 0:
        for name in test_datasets or cfg.get("test_datasets") or (cfg["dataset"],):
            pred, truth = evaluate_network(model, cfg, name, "test", n_test, device, workers)
            m = distance_metrics(pred, truth, calibration.sigma(pred))
            metrics["test"][name] = m.summary()
            say(f"test {name}: {m.n} segments, MAE {m.mae:.4f} m, median {m.median:.4f} m, p90 {m.p90:.4f} m, "
                f"within 1 sigma {100 * m.coverage_1sigma:.1f} %, 2 sigma {100 * m.coverage_2sigma:.1f} %")
    return calibration, metrics


def strip_for_shipping(src: str | Path, dst: str | Path) -> Path:
    """Copy checkpoint ``src`` to ``dst`` without the optimiser and scheduler state (weights, constructor
    arguments, sigma calibration, history, config and metrics kept): a few hundred kB."""
    ckpt = read_checkpoint(src)
    model = network_from_checkpoint(ckpt, str(src))
    extra = {k: v for k, v in ckpt.items() if k not in ("format", "version", "model_class", "model_args",
                                                           "state_dict", "optimizer")}
    return save_checkpoint_atomic(dst, model, extra)


def ship_model(src: str | Path, dst: str | Path, notes: str = "") -> tuple[Path, Path]:
    """Write the package model ``dst`` (``.pt``, weights only) and its description ``dst`` with ``.json``.

    The description holds the config that trained it, the sigma calibration, the measured validation and test
    metrics (with their sample counts), the training budget (epochs, segments seen, minutes), the date and
    the machine, and ``notes`` (caveats of the figures). ``src`` should have been through :func:`finalize`.
    """
    dst = Path(dst).with_suffix(".pt")
    ckpt = read_checkpoint(src)
    if ckpt.get("sigma_calibration") is None:
        raise UserError(f"{src} has no sigma calibration; run finalize on it first")
    model = network_from_checkpoint(ckpt, str(src))
    cfg = dict(ckpt.get("train_config") or {})
    # The whole run's budget is in last.pt (best.pt's history stops at the best epoch).
    last = Path(src).with_name("last.pt")
    history = list((read_checkpoint(last) if last.is_file() else ckpt).get("history") or [])
    info = {
        "model_class": ckpt["model_class"],
        "model_args": ckpt["model_args"],
        "parameters": int(sum(p.numel() for p in model.parameters() if p.requires_grad)),
        "train_config": cfg,
        "sigma_calibration": ckpt["sigma_calibration"],
        "metrics": ckpt.get("metrics"),
        "training": {
            "epochs_run": len(history),
            "best_epoch": int(ckpt.get("epoch", 0)),
            "segments_seen": int(len(history) * cfg.get("epoch_samples", 0)),
            "minutes": round(sum(h.get("seconds", 0.0) for h in history) / 60, 1),
            "mean_samples_per_s": round(float(np.mean([h["samples_per_s"] for h in history])), 1)
            if history else None,
            "torch_threads": cfg.get("threads"),
            "data_workers": cfg.get("num_workers"),
        },
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": machine_description(),
        "versions": ckpt.get("versions"),
        "notes": notes or cfg.get("notes", ""),
    }
    strip_for_shipping(src, dst)
    os.chmod(dst, 0o644)  # a package file, readable by everyone (the temporary file was private)
    return dst, write_json(dst.with_suffix(".json"), info)


def ship_external_model(src: str | Path, dst: str | Path, calibration_data: Mapping[str, Any], *, source: str,
                        licence: str, notes: str = "", device: str = "cpu",
                        log: Callable[[str], None] | None = None) -> tuple[Path, Path]:
    """Ship a model trained elsewhere (e.g. the paper authors' released file) as the package model ``dst``.

    ``dst`` (``.pt``) holds the weights, ``licence`` (the weights' licence notice), the source's ``epoch``
    and a sigma calibration fitted here exactly as :func:`finalize` fits a trained model's
    (:func:`calibrate_and_measure`), on the data keys of ``calibration_data`` (``dataset``, ``val_samples``,
    ``calibrate_t60``, ``segment_seconds``, ``sigma_min``, ``test_samples``, ``test_datasets``,
    ``eval_batch_size``, ``seed``); no optimiser state. ``dst`` with ``.json`` describes it: ``source``,
    the calibration data, the calibration and its metrics, date, machine, ``licence`` and ``notes``.
    """
    from frontends.checkpoint import package_versions

    say = log if log is not None else (lambda msg: print(msg, file=sys.stderr, flush=True))
    dst = Path(dst).with_suffix(".pt")
    ckpt = read_checkpoint(src)
    model = network_from_checkpoint(ckpt, str(src)).to(device)
    cfg = dict(calibration_data)
    calibration, metrics = calibrate_and_measure(model, cfg, {}, device=device, say=say)
    metrics["sigma_calibration_data"] = _plain(cfg)
    extra: dict[str, Any] = {"sigma_calibration": calibration.to_dict(), "metrics": metrics, "licence": licence}
    if isinstance(ckpt.get("epoch"), int):
        extra["epoch"] = ckpt["epoch"]
    save_checkpoint_atomic(dst, model.cpu(), extra)
    os.chmod(dst, 0o644)  # a package file, readable by everyone (the temporary file was private)
    info = {
        "model_class": ckpt["model_class"],
        "model_args": ckpt["model_args"],
        "parameters": int(sum(p.numel() for p in model.parameters() if p.requires_grad)),
        "source": source,
        "sigma_calibration": calibration.to_dict(),
        "metrics": metrics,
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": machine_description(),
        "versions": package_versions(),
        "licence": licence,
        "notes": notes,
    }
    return dst, write_json(dst.with_suffix(".json"), info)


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(_plain(data), indent=2, sort_keys=False) + "\n")
    os.replace(tmp, path)
    return path


# ---------------------------------------------------------------------------------------------- cost


@dataclass(frozen=True)
class NetworkCost:
    """Size and cost of a network for one segment: trainable parameters, multiply-accumulates (counted with
    ``torch.utils.flop_counter``, FLOPs / 2) and the median latency (ms) at batch 1 on one thread."""

    parameters: int
    macs: float
    latency_ms: float


def network_cost(model: Any, segment_seconds: float = 0.2, fs: int = 16000, repeats: int = 20) -> NetworkCost:
    """Measure :class:`NetworkCost` of ``model`` on a ``segment_seconds`` random segment (CPU)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    model = model.cpu().eval()
    x = torch.randn(1, int(round(segment_seconds * fs)), generator=torch.Generator().manual_seed(0))
    params = sum(p.numel() for p in model.parameters() if p.requires_grad)
    with torch.inference_mode():
        counter = FlopCounterMode(display=False)
        with counter:
            model(x)
        macs = counter.get_total_flops() / 2
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            for _ in range(3):
                model(x)
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                model(x)
                times.append(time.perf_counter() - t0)
        finally:
            torch.set_num_threads(threads)
    return NetworkCost(int(params), float(macs), 1000 * float(np.median(times)))
