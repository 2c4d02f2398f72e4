# A seconds-long smoke run for the tests: a small Filter-Attention network on the synthetic stand-in data.
model: filter_attention
model_args: {channels: 8, n_blocks: 1, n_heads: 2, att_channels: 2, gru_hidden: 8}
dataset: synthetic
calibrate_t60: false
segment_seconds: 0.1
epochs: 2
epoch_samples: 48
val_samples: 32
test_samples: 32
batch_size: 16
eval_batch_size: 32
lr: 0.003
lr_factor: 0.8
lr_patience: 10
grad_clip: 5.0
num_workers: 0
prefetch_factor: 2
threads: 1
compile: false
seed: 0
max_minutes: null
sigma_min: 0.02
notes: "smoke-test recipe; not meant to be accurate"
