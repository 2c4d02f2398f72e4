# `mono-ssl demo`: the paper's real-world experiment (Section V), simulated. Units: m, s, rad.
room:
  dim: [5.9, 6.9, 2.9]          # the paper's room, m
  rt60: 0.6                     # s
  calibrate_t60: false          # true: the simulated RIRs' measured T60 matches rt60 (see mono_ssl.sim)
# Where the global frame (the robot's start pose) sits in the room: x, y (m), heading (rad). The circle
# then spans room x 1.9-3.9 m; a source with larger global x is nearer the x = 5.9 m wall, as in the paper.
frame_origin: [2.9, 2.0, 0.0]
source:
  position: [2.0, 2.5]          # Location A, global frame, m
  height: 1.2                   # above the floor, m
microphone:
  offset: [0.0, 0.0]            # in the robot frame, m
  height: 1.5                   # above the floor, m (the training data's microphone height)
trajectory:                     # the paper's: a 1 m circle from the origin heading +x, counter-clockwise
  type: circle
  radius: 1.0
  speed: 0.04                   # m/s: one lap takes 157 s
  laps: 1.0
  rate: 10.0                    # pose rate, Hz
audio:
  fs: 16000
  snr_db: null                  # sensor noise SNR, dB; null: none
  update_interval: 0.1          # the RIR follows the microphone every 0.1 s
seed: 0
pipeline:
  window: 0.2                   # segment length fed to the front-end, s (the paper's default)
  hop: 0.1                      # a new segment every 0.1 s (the robot publishes 0.1 s of audio)
  chunk: null                   # audio chunk size fed to the pipeline, s; null: the hop
frontend:
  type: neural                  # the shipped Filter-Attention model
backends:                       # label: a shipped configs/backends/<name>.yaml, a YAML path, or {type: ..., ...}
  ekf: ekf
  ukf: ukf
  isam2: isam2
  batch: batch
  # iSAM2 that also estimates a range scale shared by all ranges: a learned distance estimator in a room it
  # has not heard makes distance-proportional errors, which a filter cannot absorb and a smoother can.
  isam2-scale: {type: isam2, calibration: scale}
scoring:
  radius: 0.5                   # converged = error stays within this many metres, m
