# Directional: the Sabine rooms (configs/sim/sabine.yaml: offices to halls, each T60 from the room's size and a
# drawn absorption, random heights, device responses, five kinds of noise, both RIR modes) heard from a real
# loudspeaker's directivity: omnidirectional at low frequencies, narrowing above a crossover drawn in 0.5-2 kHz
# to a first-order pattern from cardioid-like to hypercardioid (a = 0.25-0.7), facing the microphone in 80 % of
# the samples. In the measured RIRs of the AIR meeting room the direct sound stands 4.3 dB higher above the
# reverberation than in the omnidirectional FRAM simulation of the same room, T60 and distance (+6 to +7 dB in
# the 2 and 6.7 kHz octaves, -0.4 dB at 1 kHz); in the booth it matches (+0.3 dB): benchmarks/real_rirs_drr.py
# (measured, not trained on). In the hall (T30 5-6 s) the faithful mode makes the direct sound 11 dB too strong
# against the reverberation and the T60-calibrated mode comes within 2-5 dB, while in the booth and the meeting
# room (0.23-0.35 s) and in the paper's room (0.6 s, where the authors' real-room model reads the faithful mode
# best) the faithful mode is the closer one: rooms over 1 s (0.6 < 1 < 5) take the T60-calibrated mode, and T60
# reaches 6 s in the largest halls.
# Split by room: test and validation rooms are never trained on.
name: directional
seed: 2002
fs: 16000
rooms: 2000
room_min: [2.5, 3.0, 2.4]
room_max: [30.0, 40.0, 12.0]
room_draw: log
rt60: [0.15, 6.0]
absorption: [0.1, 0.6]
rt60_clip: false
mic_grid: [3, 3]
mic_wall_margin: 0.5
mic_height: [0.2, 1.6]
sources_per_mic: 25
source_height: [0.3, 2.2]
source_distance: [0.3, 8.0]   # horizontal, capped where the room ends
source_wall_margin: 0.2
split_by: room
split_fractions: [0.9, 0.05, 0.05]
segment_seconds: 0.2
calibrate_t60: mix
calibrated_fraction: 0.35
calibrated_above: 1.0      # every room with a T60 over 1 s in the T60-calibrated mode
method: fram
signal:
  f0: 0.0
  f1: 8000.0
  period: 0.1
  level_dbfs: [-40.0, -15.0]
augment:
  sweep_phase: random
  directivity: [0.25, 0.7]
  directivity_hz: [500.0, 2000.0]
  aim_probability: 0.8
  response_probability: 0.8
  eq_db: 6.0
  highpass_hz: [50.0, 400.0]
  lowpass_hz: [5000.0, 8000.0]
  noise_probability: 0.9
  noise_snr_db: [10.0, 40.0]
  noise_kinds: {white: 2, pink: 1, brown: 1, babble: 1, hum: 1}
