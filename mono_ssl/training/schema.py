"""The training config: every key of a recipe (``configs/train/*.yaml``), with the paper's recipe as defaults."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mono_ssl.config import Param, load_config, non_negative, parse_params, plain, positive
from mono_ssl.errors import ConfigError


def _calibrate_ok(value: Any) -> bool:
    return value is None or isinstance(value, bool) or value == "mix"


#: Every key of a training config, with the paper's recipe as the defaults.
TRAIN_PARAMS: dict[str, Param] = {
    "model": Param("filter_attention", "str", "network: filter_attention (the paper's) or seldnet (Neri et al.)",
                   choices=("filter_attention", "seldnet")),
    "model_args": Param({}, "mapping", "constructor arguments of the network (empty: the paper's sizes)"),
    "init": Param(None, "str", "start from the weights of this checkpoint file or shipped model name (shipped, "
                               "paper-room, distilled, distilled-wide, distilled-omni); null: random weights. "
                               "Ignored when resuming", nullable=True),
    "teachers": Param(None, "any", "distillation: train toward the mean of these models' segment predictions "
                                   "(shipped model names or checkpoint files, e.g. [shipped, paper-room]) instead "
                                   "of the true distances; validation and the best checkpoint then follow that "
                                   "target too, the sigma calibration and the test metrics the true distances; "
                                   "null: the true distances", nullable=True,
                      check=lambda v: isinstance(v, list) and v and all(isinstance(x, str) for x in v),
                      check_doc="a non-empty list of model names or checkpoint paths"),
    "teachers_hear": Param("same", "str", "distillation: what the teachers hear of each segment: the same audio "
                                          "as the student, or the same segment from an omnidirectional loudspeaker "
                                          "(a data set with directional loudspeakers: the student learns to read "
                                          "their audio as the teachers read an omnidirectional one)",
                           choices=("same", "omnidirectional")),
    "dataset": Param("sim1", "str", "data set name for mono_ssl.sim.load_dataset_spec (sim1..sim4, wide, a "
                                    "YAML path), or synthetic"),
    "calibrate_t60": Param(False, "any", "RIR mode: false (faithful FRAM-RIR), true (T60-calibrated), mix, or "
                                         "null (the data set's own)",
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
    "max_minutes": Param(None, "float", "training time budget over all resumed runs together: no epoch starts "
                                        "that would overrun it (null: none)",
                         check=positive, check_doc="> 0", nullable=True),
    "checkpoint_minutes": Param(None, "float", "also write last.pt, with the data position, every this many "
                                               "minutes within an epoch (null: at the end of every epoch only)",
                                check=positive, check_doc="> 0", nullable=True),
    "sigma_min": Param(0.02, "float", "floor of the calibrated sigma (m)", check=positive, check_doc="> 0"),
    "notes": Param("", "str", "free text kept with the checkpoint (why this recipe)"),
}


def parse_train_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """Validate a training config (every key read, defaults filled in)."""
    cfg = parse_params(TRAIN_PARAMS, config, owner="the training config", ignore=())
    cfg["model_args"] = plain(cfg["model_args"])
    if cfg["teachers_hear"] != "same" and not cfg["teachers"]:
        raise ConfigError(f"the training config: teachers_hear {cfg['teachers_hear']!r} needs teachers (a list of "
                          f"models to distil from)")
    return cfg


def load_train_config(path: str | Path) -> dict[str, Any]:
    """Read and validate a training config file (a name like ``cpu`` means ``configs/train/cpu.yaml``)."""
    from mono_ssl.paths import find_config

    return parse_train_config(load_config(find_config(path, "train")))
