# The directional recipe from the paper authors' real-room weights: the sabine_paper_room recipe
# (configs/train/sabine_paper_room.yaml) on the directional data set (configs/sim/directional.yaml), whose
# loudspeakers are omnidirectional at low frequencies and directional above a crossover:
#   mono-ssl train --config directional_paper_room --out training/directional_paper_room --quiet --minutes 90 [--resume]
model: filter_attention
model_args: {front: authors, attention_norm: bin}
init: paper-room
dataset: directional
calibrate_t60: null           # the data set's own mix (35 % T60-calibrated)
segment_seconds: 0.2
epochs: 5000
epoch_samples: 16800
val_samples: 1680
test_samples: 1000
test_datasets: [directional, sabine, sim1, sim4]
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
notes: "directional recipe from the paper-room weights: the Sabine rooms heard from loudspeakers that narrow above a crossover; resumable CPU sessions"
