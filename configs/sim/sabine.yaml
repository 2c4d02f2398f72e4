# Sabine: the wide rooms (offices to halls, random heights, directivity, device responses, five kinds of noise,
# both RIR modes), but each room's T60 follows its size as in real rooms: Sabine's T60 = 0.161 V / (S a) for a
# mean wall absorption a drawn log-uniformly in 0.1-0.6, clipped into 0.15-2.0 s. A 3 x 4 x 2.5 m office then
# gets 0.15-0.82 s, a 6 x 8 x 3 m meeting room 0.21-1.29 s and a 30 x 40 x 12 m hall 0.95-2.0 s; drawn
# independently of the size (wide.yaml), small rooms are as reverberant as halls, which no real office is.
# - the loudspeaker: first-order patterns from omnidirectional to hypercardioid (a = 0.25-1), facing the
#   microphone in half the samples (a measurement setup; up to +6 dB of direct sound re. an omni source) and a
#   random way in the others. On the measured RIRs of real rooms the shipped model reads the booth and the
#   meeting room at 0.56-0.59 x their distance; with their direct sound 6 dB weaker it reads them at 0.99-1.00 x.
# Split by room: test and validation rooms are never trained on.
name: sabine
seed: 2002
fs: 16000
rooms: 2000
room_min: [2.5, 3.0, 2.4]
room_max: [30.0, 40.0, 12.0]
room_draw: log
rt60: [0.15, 2.0]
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
method: fram
signal:
  f0: 0.0
  f1: 8000.0
  period: 0.1
  level_dbfs: [-40.0, -15.0]
augment:
  sweep_phase: random
  directivity: [0.25, 1.0]
  aim_probability: 0.5
  response_probability: 0.8
  eq_db: 6.0
  highpass_hz: [50.0, 400.0]
  lowpass_hz: [5000.0, 8000.0]
  noise_probability: 0.9
  noise_snr_db: [10.0, 40.0]
  noise_kinds: {white: 2, pink: 1, brown: 1, babble: 1, hum: 1}
