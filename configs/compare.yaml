# `mono-ssl compare`: backends x window lengths over rooms, the paper's source locations A-D,
# trajectories and seeds (Section V, Table IV). Units: m, s, rad.
rooms:                          # each: dim (m), rt60 (s), optional calibrate_t60 and frame_origin
  - {dim: [5.9, 6.9, 2.9], rt60: 0.6}
  - {dim: [5.6, 6.6, 2.7], rt60: 0.45}
  - {dim: [6.3, 7.3, 3.3], rt60: 0.75}
frame_origin: [2.9, 2.0, 0.0]   # the global frame in room coordinates (x, y, heading)
sources:                        # global frame, m
  A: [2.0, 2.5]
  B: [2.5, 2.5]
  C: [1.5, 2.5]
  D: [2.0, 2.0]
source_height: 1.2              # m
microphone:
  offset: [0.0, 0.0]
  height: 1.5
trajectories:
  circle: {type: circle, radius: 1.0, speed: 0.04, laps: 1.0, rate: 10.0}
seeds: [0, 1]
seed: 0                         # base seed mixed into every recording's seed
windows: [0.2, 0.4, 0.6, 0.8]   # s
audio:
  fs: 16000
  snr_db: 30.0
  update_interval: 0.1
  source_clock_ppm: 40.0        # the loudspeaker's clock against the microphone's, ppm
  source_phase: null            # drawn from each recording's seed
pipeline:
  hop: 0.1
  chunk: null
frontends:
  neural: {type: neural}
  toa: {type: toa}              # pseudo-ranges from the chirp's arrival time
backends:                       # `frontends:` names the front-ends a backend takes (see configs/demo.yaml)
  ekf: {type: ekf, frontends: [neural]}
  ukf: {type: ukf, frontends: [neural]}
  isam2: {type: isam2, frontends: [neural]}
  batch: {type: batch, frontends: [neural]}
  isam2-scale: {type: isam2, calibration: scale, frontends: [neural], sigma_scale: {neural: 20}}  # + a range scale
  toa-ekf: {type: ekf, frontends: [toa]}
  toa-isam2: {type: isam2, frontends: [toa]}
  fused-isam2: {type: isam2, calibration: scale, frontends: [neural, toa], sigma_scale: {neural: 20}}
scoring:
  radius: 0.5
