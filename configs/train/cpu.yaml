# The reduced CPU recipe: the paper's network, loss, optimiser, batch and clipping, sized to reach the best
# accuracy 2 CPU cores allow in about an hour. It is the shipped model's recipe (shipped.yaml) on Sim1
# (the data set of the paper's Table II, and of compare-frontends) with a 60-minute budget and the paper's
# plateau patience (10; shipped.yaml's 4 predates the faster training).
# Why each change from paper.yaml:
# - 3,360-segment epochs: an hour is ~100 epochs of 8,000 on this machine; shorter epochs let the paper's
#   10-epoch plateau rule act within the budget. With patience 10 the hour gave test MAE 0.468 m on 1,000
#   Sim1 segments (0.455 m on the whole split); with patience 4 the rate fell to 1e-6 by epoch ~200 and
#   the same hour gave 0.501 m.
# - 840 validation segments drawn once from the split: validating costs seconds, not minutes.
# - two torch threads whose idle waits spin (omp_wait_policy: active) and one data worker that caches the
#   rendered room responses (data_cache_mb; Sim1's 36,000 responses take ~440 MiB): on an otherwise idle
#   2-core machine this is the fastest setting measured (benchmarks/training.py). On a machine shared with
#   other work, spinning threads steal each other's core: use threads: 1 and omp_wait_policy: null there.
# - max_minutes 60: no epoch starts that would overrun the hour; every epoch writes last.pt and best.pt.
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
lr_patience: 10
grad_clip: 5.0
num_workers: 1
prefetch_factor: 4
data_cache_mb: 512
threads: 2
omp_wait_policy: active
compile: false
seed: 0
max_minutes: 60
sigma_min: 0.02
notes: "reduced CPU recipe: 60 min on 2 CPU cores"
