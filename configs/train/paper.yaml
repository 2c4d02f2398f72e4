# The paper's training recipe (Section III-B): MSE loss, Adam at 1e-3, batch 84, learning rate x0.8 after
# 10 epochs without improvement, gradient clipping at 5, 200 epochs of 8,000 random 0.2 s segments.
# Sim1 is the data set of the paper's Table II comparison; pick sim2/sim3/sim4 for the others.
# On a GPU this is an hour or two; on 2 CPU cores it is days (see cpu.yaml).
model: filter_attention
model_args: {}              # the paper's sizes (42,911 parameters)
dataset: sim1
calibrate_t60: false        # the published FRAM-RIR, as the paper trained
segment_seconds: 0.2
epochs: 200
epoch_samples: 8000
val_samples: null           # the whole validation split
test_samples: 1000
test_datasets: null         # the training data set's test split
batch_size: 84
eval_batch_size: 256
lr: 0.001
lr_factor: 0.8
lr_patience: 10
grad_clip: 5.0
num_workers: 2
prefetch_factor: 4
threads: 0                  # torch's default
compile: false
seed: 0
max_minutes: null
sigma_min: 0.02
notes: "the paper's recipe"
