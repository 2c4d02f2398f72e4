# Sim1 (the paper's Table I): one 5.9 x 6.9 x 2.9 m room, T60 0.6 s, 900 microphones (a 30 x 30 grid
# 0.5 m from the walls, 1.5 m high), 50 sources per microphone: 45,000 samples, split by microphone.
name: sim1
seed: 1001
fs: 16000
rooms: 1
room_min: [5.9, 6.9, 2.9]
room_max: [5.9, 6.9, 2.9]
rt60: [0.6, 0.6]
mic_grid: [30, 30]
mic_wall_margin: 0.5
mic_height: 1.5
sources_per_mic: 50
source_height: [0.5, 2.0]
source_distance: [0.1, 6.0]   # horizontal, capped where the room ends
source_wall_margin: 0.1
split_by: mic
split_fractions: [0.8, 0.05, 0.15]
segment_seconds: 0.2
calibrate_t60: mix            # false: published FRAM-RIR; true: calibrated T60; mix: either, per sample
method: fram
signal:
  f0: 0.0
  f1: 8000.0
  period: 0.1
  level_dbfs: [-25.0, -20.0]
