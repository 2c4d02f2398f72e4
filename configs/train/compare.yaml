# `mono-ssl compare-frontends --config compare`: the paper's Table II comparison under one recipe and one
# budget. Both networks (Filter-Attention and SeldNet) train with the reduced CPU recipe (cpu.yaml: Sim1, the
# paper's loss, optimiser, batch and clipping) for the same wall-clock budget of 20 minutes each, then are tested
# on the same 1,000 Sim1 test segments. An equal time budget, not an equal number of samples: SeldNet costs
# more per sample, which is part of what the comparison measures.
model: filter_attention
model_args: {}
dataset: sim1
calibrate_t60: false
segment_seconds: 0.2
epochs: 400
epoch_samples: 3360
val_samples: 840
test_samples: 1000
test_datasets: null
batch_size: 84
eval_batch_size: 168
lr: 0.001
lr_factor: 0.8
lr_patience: 4
grad_clip: 5.0
num_workers: 1
prefetch_factor: 4
threads: 1
compile: false
seed: 0
max_minutes: 20
sigma_min: 0.02
notes: "compare-frontends: both networks, the cpu recipe, 20 min each on 2 CPU cores"
