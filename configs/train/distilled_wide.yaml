# The distilled model distilled further on the rooms a robot meets: the same teachers (the shipped and
# paper-room models' mean), from the distilled weights, on the directional data set (configs/sim/directional.yaml:
# offices to halls, T60 0.15-6 s, loudspeakers from omnidirectional to hypercardioid, five kinds of noise, both
# RIR modes). The distilled model only heard Sim4's rooms (T60 <= 0.75 s) and reads a hall unlike its teachers;
# a student matches its teachers only on the audio it is distilled on.
#   mono-ssl train --config distilled_wide --out training/distilled_wide --quiet [--resume]
model: filter_attention
model_args: {}
init: distilled
teachers: [shipped, paper-room]
dataset: directional
calibrate_t60: null           # the data set's own mix (35 % T60-calibrated, every room over 1 s)
segment_seconds: 0.2
epochs: 400
epoch_samples: 3360
val_samples: 840
test_samples: 1000
test_datasets: [sim1, sim4, directional]
batch_size: 84
eval_batch_size: 168
lr: 0.0001
lr_factor: 0.8
lr_patience: 4
grad_clip: 5.0
num_workers: 1
prefetch_factor: 4
threads: 1
compile: false
seed: 1
max_minutes: 50
sigma_min: 0.02
notes: "distilled on the directional rooms (T60 to 6 s), from the distilled weights"
