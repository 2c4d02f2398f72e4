# A shortened demo for tests: a quarter lap driven ten times faster, the oracle front-end (no network).
room:
  dim: [5.9, 6.9, 2.9]
  rt60: 0.6
  calibrate_t60: false
frame_origin: [2.9, 2.0, 0.0]
source:
  position: [2.0, 2.5]
  height: 1.2
microphone:
  offset: [0.0, 0.0]
  height: 1.5
trajectory:
  type: circle
  radius: 1.0
  speed: 0.4                    # m/s
  laps: 0.5                     # 7.9 s of audio
  rate: 10.0
audio:
  fs: 16000
  snr_db: 30.0
  update_interval: 0.1
seed: 0
pipeline:
  window: 0.2
  hop: 0.1
  chunk: 0.05
frontend:
  type: oracle                  # the true distance plus noise; `source` defaults to the simulated source
  noise_std: 0.05
  seed: 0
backends:
  ekf: ekf
  ukf: ukf
  isam2: isam2
  batch: batch
scoring:
  radius: 0.5
