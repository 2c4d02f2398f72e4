# Wide: what a robot's microphone may hear in rooms it has never been in, for a front-end that must generalise
# beyond Sim1-Sim4's one room size. Split by room: test and validation rooms are never trained on.
# - 2,000 rooms from small offices (2.5 x 3 x 2.4 m) to halls (30 x 40 x 12 m), sizes log-uniform with a
#   little independent aspect; T60 0.2-1.5 s, no shorter than 1.25 x what the room allows with fully
#   absorbing walls (rt60_clip), so large halls are not impossibly dry.
# - 9 microphone positions per room at random heights 0.2-1.6 m (a robot's microphone), 25 sources each at
#   0.3-2.2 m high, horizontal distances 0.3-8 m (capped where the room ends).
# - both RIR modes: 35 % T60-calibrated, 65 % the published FRAM-RIR (issue #13: the faithful mode sits
#   closer to the paper's real room).
# - the source: the periodic 0-8 kHz, 0.1 s chirp at a random starting phase (sine, cosine or between), a
#   loudspeaker from omnidirectional to nearly cardioid facing a random way, and for 80 % of the samples a
#   random loudspeaker-and-microphone response (band edges 50-400 Hz and 5-8 kHz, a smooth +-6 dB EQ).
# - 90 % of the segments carry background noise at 10-40 dB SNR: white, pink, brown, babble or mains hum.
# - levels -40..-15 dBFS RMS, wider than Sim1-Sim4's, since a microphone's gain is not known.
name: wide
seed: 2001
fs: 16000
rooms: 2000
room_min: [2.5, 3.0, 2.4]
room_max: [30.0, 40.0, 12.0]
room_draw: log
rt60: [0.2, 1.5]
rt60_clip: true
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
  directivity: [0.6, 1.0]
  response_probability: 0.8
  eq_db: 6.0
  highpass_hz: [50.0, 400.0]
  lowpass_hz: [5000.0, 8000.0]
  noise_probability: 0.9
  noise_snr_db: [10.0, 40.0]
  noise_kinds: {white: 2, pink: 1, brown: 1, babble: 1, hum: 1}
