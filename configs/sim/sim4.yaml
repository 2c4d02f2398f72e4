# Sim4 (the paper's Table I): Sim3 re-split by room. Same seed and rooms as sim3 (keep them in step):
# 85 rooms train, 5 validate (90 % of the rooms for training) and 10 unseen rooms test.
# 100 microphones per room, 50 sources each.
name: sim4
seed: 1003
fs: 16000
rooms: 100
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
split_by: room
split_fractions: [0.85, 0.05, 0.10]
segment_seconds: 0.2
calibrate_t60: mix            # false: published FRAM-RIR; true: calibrated T60; mix: either, per sample
method: fram
signal:
  f0: 0.0
  f1: 8000.0
  period: 0.1
  level_dbfs: [-25.0, -20.0]
