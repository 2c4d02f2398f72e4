# distilled-wide taught to hear through a directional loudspeaker: the same teachers (the shipped and paper-room
# models' mean) and the same rooms (configs/sim/directional.yaml: offices to halls, T60 0.15-6 s, loudspeakers
# from omnidirectional to hypercardioid, facing the microphone in 80 % of the samples), but the teachers hear
# each segment from an omnidirectional loudspeaker (teachers_hear: omnidirectional) while the student hears the
# directional one. A loudspeaker that faces the microphone raises the direct sound above the reverberation
# above its crossover, and a model that has heard omnidirectional sources only reads that as nearness: on the
# directional validation rooms the teachers read a facing loudspeaker at 0.77 x what they read for an
# omnidirectional one in the same place. The student learns to read it as the teachers read the latter.
#   mono-ssl train --config distilled_omni --out training/distilled_omni --quiet [--resume]
model: filter_attention
model_args: {}
init: distilled-wide
teachers: [shipped, paper-room]
teachers_hear: omnidirectional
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
notes: "distilled-wide distilled further with the teachers hearing an omnidirectional loudspeaker, the student the directional one"
