# The Sabine recipe: the wide recipe (configs/train/wide.yaml: the paper's network from the shipped weights,
# resumable CPU sessions, epochs of 16,800 segments, one thread, one worker) on the Sabine data set
# (configs/sim/sabine.yaml), whose rooms' T60 follows their size:
#   mono-ssl train --config sabine --out training/sabine --quiet --minutes 90 [--resume]
model: filter_attention
model_args: {}
init: shipped
dataset: sabine
calibrate_t60: null           # the data set's own mix (35 % T60-calibrated)
segment_seconds: 0.2
epochs: 5000
epoch_samples: 16800
val_samples: 1680
test_samples: 1000
test_datasets: [sabine, wide, sim1, sim4]
batch_size: 84
eval_batch_size: 168
lr: 0.001
lr_factor: 0.8
lr_patience: 10
grad_clip: 5.0
num_workers: 1
prefetch_factor: 4
data_cache_mb: 0
threads: 1
omp_wait_policy: null
compile: false
seed: 0
max_minutes: null
checkpoint_minutes: 10
sigma_min: 0.05
notes: "sabine recipe: the wide rooms with each T60 from its size; from the shipped weights; resumable CPU sessions"
