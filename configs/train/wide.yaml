# The wide recipe: the paper's network (42,911 parameters) trained on the wide data set (configs/sim/wide.yaml:
# offices to halls, T60 0.2-1.5 s, random heights, directivity, device responses, five kinds of noise, both
# RIR modes), meant to run for many hours in resumable sessions of 2-3 hours on shared CPUs:
#   mono-ssl train --config wide --out training/wide --quiet --no-finalize --minutes 170 [--resume]
# last.pt (< 1 MB) is written every 10 minutes with the data position, so a session cut off loses at most
# 10 minutes and the next one, on any machine, continues exactly; its budget entry adds up the sessions.
# - init: the shipped model's weights (Sim4's rooms), not random ones. Measured on 840 wide validation
#   segments after the same 200 steps (16,800 segments) of this recipe: 1.20 m from the shipped weights,
#   1.52 m from random ones (the shipped model before training: 1.23 m).
# - epochs of 16,800 segments (200 batches) with the paper's 10-epoch plateau patience: about 30 minutes
#   of no improvement before the learning rate drops, at about 100 segments/s.
# - one torch thread, one data worker, no response cache (405,000 samples: a drawn sample is rarely
#   drawn again), since the machine is shared.
# - sigma: calibrated by finalize on 1,680 validation segments of wide's held-out rooms, floor 0.05 m; the
#   test splits of wide, Sim1 and Sim4 are measured with it.
model: filter_attention
model_args: {}
init: shipped
dataset: wide
calibrate_t60: null           # the data set's own mix (35 % T60-calibrated)
segment_seconds: 0.2
epochs: 5000
epoch_samples: 16800
val_samples: 1680
test_samples: 1000
test_datasets: [wide, sim1, sim4]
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
notes: "wide recipe: offices to halls, device responses, noise; from the shipped weights; resumable CPU sessions"
