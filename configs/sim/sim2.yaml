# Sim2 (the paper's Table I): 10 rooms between 5.4 x 6.4 x 2.5 and 6.4 x 7.4 x 3.5 m, T60 0.4-0.75 s,
# 100 microphones (a 10 x 10 grid 0.5 m from the walls, 1.5 m high), 50 sources each: 50,000 samples,
# split by microphone position within rooms.
name: sim2
seed: 1002
fs: 16000
rooms: 10
room_min: [5.4, 6.4, 2.5]
room_max: [6.4, 7.4, 3.5]
rt60: [0.4, 0.75]
mic_grid: [10, 10]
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
