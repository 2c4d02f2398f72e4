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
  snr_db: 20.0                  # sensor noise SNR, dB; null: none
  update_interval: 0.1          # the RIR follows the microphone every 0.1 s
  source_clock_ppm: 40.0        # the loudspeaker's clock runs this much fast against the microphone's
  source_phase: null            # when in its period the loudspeaker started, s; null: drawn from the seed
seed: 0
pipeline:
  window: 0.2                   # segment length fed to the front-end, s (the paper's default)
  hop: 0.1                      # a new segment every 0.1 s (the robot publishes 0.1 s of audio)
  chunk: null                   # audio chunk size fed to the pipeline, s; null: the hop
frontends:                      # label: front-end; each runs on every segment (every: k, on every k-th)
  # A range from the reverberation: the distilled model, the paper's network trained toward the mean of the
  # project's model (simulated rooms) and the paper authors' (fine-tuned in the paper's real room, this
  # scene). Its errors change over seconds, so a range every 0.8 s (every: 8) says nearly what one every
  # 0.1 s does, at an eighth of the network's cost. Others: model: paper-room or shipped, or both mixed in
  # {type: ensemble}.
  neural: {type: neural, model: distilled, every: 8}
  toa: {type: toa}              # the chirp's arrival time: a pseudo-range (distance + clock offset + drift)
# label: a shipped configs/backends/<name>.yaml, a YAML path, or {type: ..., ...}; `frontends:` names the
# front-ends whose measurements the backend takes (all of them when absent).
# The smoothers solve once a second (solve_interval: 1.0, s): the source stands still, so an estimate up to a
# second old loses nothing, and eleven backends solving ten times a second would cost more than the audio.
backends:
  # The paper's EKF and the UKF take the neural ranges with their sigma scaled by 3. A range's sigma is honest
  # for one segment, but here the errors change over 0.4-18 s, so ranges 0.8 s apart are not independent: a
  # filter that takes them as such grows overconfident and settles early on a wrong point. The factor is
  # sqrt(2 tau / hop) for an exponential correlation, 1.0-6.7 in this room (benchmarks/toa_information.py).
  ekf: {type: ekf, frontends: [neural], sigma_scale: {neural: 3}}
  ukf: {type: ukf, frontends: [neural], sigma_scale: {neural: 3}}
  isam2: {type: isam2, frontends: [neural], solve_interval: 1.0}
  batch: {type: batch, frontends: [neural], solve_interval: 1.0}
  # iSAM2 that also estimates a range scale shared by all ranges: a learned distance estimator in a room it
  # has not heard makes distance-proportional errors, which a shared scale absorbs (the filters have one per
  # landmark: calibration: scale). The ranges' sigma is scaled by 10 (see the fused backends below): taken as
  # independent, a lap of biased ranges outweighs the scale's prior and trades scale for distance.
  isam2-scale: {type: isam2, calibration: scale, frontends: [neural], sigma_scale: {neural: 10}, solve_interval: 1.0}
  # On pseudo-ranges every backend estimates the loudspeaker's clock offset and drift and the height
  # difference next to the position.
  toa-ekf: {type: ekf, frontends: [toa]}
  toa-ukf: {type: ukf, frontends: [toa]}
  toa-isam2: {type: isam2, frontends: [toa], solve_interval: 1.0}
  toa-batch: {type: batch, frontends: [toa], solve_interval: 1.0}
  # Both: the neural ranges (with their own scale) and the pseudo-ranges (with their clock). A learned
  # range's error is a room- and position-dependent bias that changes slowly (over 0.4-43 s here): a lap's 196
  # ranges carry the information of a few independent ones, so the fused backends take them with their
  # sigma scaled by 10 (about sqrt(196 / 2)); as if independent, they would outweigh the pseudo-ranges'
  # geometry.
  fused-ekf: {type: ekf, frontends: [neural, toa], sigma_scale: {neural: 10}}
  fused-isam2: {type: isam2, calibration: scale, frontends: [neural, toa], sigma_scale: {neural: 10},
                solve_interval: 1.0}
scoring:
  radius: 0.5                   # converged = error stays within this many metres, m
