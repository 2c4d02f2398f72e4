# The mixture of two models in one network: the paper's network trained toward the mean of the shipped
# and paper-room models' predictions (teachers) on Sim4's training rooms, starting from the shipped weights.
# On measured RIRs of rooms that neither model heard, their mean (the `ensemble` front-end) errs less than
# either, as their biases by room differ; one network costs half the mixture's inference.
# Data and budget as configs/train/shipped.yaml (Sim4, RIR mode mix, 3,360-segment epochs, one torch thread
# and one data worker); a lower learning rate, as it starts from trained weights.
model: filter_attention
model_args: {}
init: shipped
teachers: [shipped, paper-room]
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
lr: 0.0002
lr_factor: 0.8
lr_patience: 4
grad_clip: 5.0
num_workers: 1
prefetch_factor: 4
threads: 1
compile: false
seed: 1
max_minutes: 45
sigma_min: 0.02
notes: "distilled: the shipped + paper-room mean in one network, Sim4 mix, from the shipped weights, 45 CPU minutes"
