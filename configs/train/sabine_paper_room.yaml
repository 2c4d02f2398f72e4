# The Sabine recipe from the paper authors' real-room weights: configs/train/sabine.yaml (the Sabine data set,
# resumable CPU sessions, epochs of 16,800 segments, one thread, one worker) started from the paper-room model
# (their architecture's input front and attention norm), to keep what a real room taught it:
#   mono-ssl train --config sabine_paper_room --out training/sabine_paper_room --quiet --minutes 90 [--resume]
model: filter_attention
model_args: {front: authors, attention_norm: bin}
init: paper-room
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
notes: "sabine recipe from the paper-room weights: the wide rooms with each T60 from its size; resumable CPU sessions"
