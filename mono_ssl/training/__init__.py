"""Training of the neural range front-ends (paper Section III-B) on CPU, one GPU, or several with torchrun.

The paper's recipe is the default of every key (``configs/train/paper.yaml``): MSE loss, Adam at 1e-3,
batch 84, the learning rate times 0.8 after 10 epochs without improvement of the validation loss,
gradient-norm clipping at 5, 200 epochs of 8,000 random 0.2 s segments. Each epoch draws a fresh random
subset of the training split (the simulated data sets are generated on the fly, deterministically from
their index), so a long split is seen without repetition.

The modules, in the order a run meets them:

* :mod:`.schema` -- the training config (:data:`TRAIN_PARAMS`);
* :mod:`.data` -- data sets by name, the per-epoch segment draw, the loaders;
* :mod:`.networks` -- the networks by name, starting weights, prediction, size and cost;
* :mod:`.distributed` -- the device and the torchrun process group;
* :mod:`.checkpoints` -- ``last.pt`` / ``best.pt``, the data position and the budget of a resumable run;
* :mod:`.loop` -- :func:`train`;
* :mod:`.calibration` -- :func:`finalize`: sigma calibration on the validation split, test metrics;
* :mod:`.shipping` -- package models with their descriptions;
* :mod:`.finetune` -- room adaptation on recordings at known distances (:func:`finetune`).

Importing this package does not load torch (``apply_omp_wait_policy`` must act before torch loads).
"""

from .calibration import calibrate_and_measure, evaluate_network, finalize
from .checkpoints import (
    Budget,
    DataPosition,
    machine_description,
    network_from_checkpoint,
    read_checkpoint,
    save_checkpoint_atomic,
    write_json,
)
from .data import EpochIndexed, EpochSubsetSampler, SyntheticDistanceDataset, make_dataset, make_loader
from .distributed import DistContext, init_distributed, resolve_device
from .finetune import FinetuneResult, FinetuneSettings, finetune, write_finetuned
from .loop import TrainResult, apply_omp_wait_policy, train
from .networks import MODEL_CLASS_NAMES, NetworkCost, build_network, model_class, network_cost, predict
from .schema import TRAIN_PARAMS, load_train_config, parse_train_config
from .shipping import model_lineage, ship_external_model, ship_model, strip_for_shipping

__all__ = [
    "MODEL_CLASS_NAMES",
    "TRAIN_PARAMS",
    "Budget",
    "DataPosition",
    "DistContext",
    "EpochIndexed",
    "EpochSubsetSampler",
    "FinetuneResult",
    "FinetuneSettings",
    "NetworkCost",
    "SyntheticDistanceDataset",
    "TrainResult",
    "apply_omp_wait_policy",
    "build_network",
    "calibrate_and_measure",
    "evaluate_network",
    "finalize",
    "finetune",
    "init_distributed",
    "load_train_config",
    "machine_description",
    "make_dataset",
    "make_loader",
    "model_class",
    "model_lineage",
    "network_cost",
    "network_from_checkpoint",
    "parse_train_config",
    "predict",
    "read_checkpoint",
    "resolve_device",
    "save_checkpoint_atomic",
    "ship_external_model",
    "ship_model",
    "strip_for_shipping",
    "train",
    "write_finetuned",
    "write_json",
]
