# The recipe of the shipped model (frontends/models/filter_attention.pt): the paper's network and loss,
# trained within a CPU budget on a multi-room set so that it generalises to rooms it has not heard.
#
# Data: Sim4 = Sim3's 100 rooms re-split by room, so training sees 85 rooms and the test split holds 10
# unseen rooms (Sim3's own test split shares rooms, and some (room, mic, source) triples, with Sim4's
# training rooms, so its figure is optimistic). calibrate_t60 "mix": per sample either the published
# FRAM-RIR or the T60-calibrated variant, so the model copes with both decay behaviours (real rooms sit
# between them).
# Budget: 2 shared CPU cores, one torch thread and one data worker (two threads run slower than one when
# other processes load the machine); max_minutes stops it before an epoch that would overrun, and every
# epoch writes last.pt/best.pt, so a cut-off run is usable.
# Differences from the paper (paper.yaml): shorter epochs (3,360 segments instead of 8,000) with a shorter
# plateau patience, so the learning rate can still drop within the budget; a fixed 840-segment validation
# draw instead of the whole split, so validating costs seconds.
model: filter_attention
model_args: {}
dataset: sim4
calibrate_t60: mix
segment_seconds: 0.2
epochs: 400
epoch_samples: 3360
val_samples: 840
test_samples: 1000
test_datasets: [sim1, sim2, sim3, sim4]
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
max_minutes: 100
sigma_min: 0.02
notes: "shipped model: Sim4 (85 training rooms), FRAM-RIR mix, CPU budget of 100 min on 2 shared cores"
