# `mono-ssl localize --audio REC.wav --poses POSES.csv --config localize.yaml`: a real recording.
audio:
  channel: 0                    # channel of a multichannel file (the paper used the array's first microphone)
  start_time: 0.0               # time of the first sample on the poses' clock, s
poses:
  format: auto                  # csv (header time,x,y,theta), tum, or auto
microphone:
  offset: [0.0, 0.0]            # microphone (x, y) in the robot frame, m
pipeline:
  window: 0.2                   # s
  hop: 0.1                      # s
  chunk: null                   # s; null: the hop
frontends:                      # each runs on every segment (every: k, on every k-th)
  # distance from reverberation: the distilled-omni model (one network trained toward the mean of the
  # project's and the paper authors' models on rooms from offices to halls, reading a loudspeaker that faces
  # the microphone as they read an omnidirectional one), the lowest error on measured RIRs of three rooms none
  # of them heard (0.39 m), with a sigma that covered it (100 % within 2 sigma); a range every 0.8 s: its
  # errors change slowly, so more often says little more, at the network's full cost
  neural: {type: neural, model: distilled-omni, every: 8}
  toa: {type: toa}              # the chirp's arrival time (the source must play the known chirp)
backends:                       # swap the estimator here: one line per backend; `frontends:` routes it
  ekf: {type: ekf, frontends: [neural], sigma_scale: {neural: 3}}   # the paper's EKF on neural ranges (their
  # sigma scaled by 3: errors correlated over seconds make ranges 0.8 s apart worth fewer independent ones)
  isam2-scale: {type: isam2, calibration: scale, frontends: [neural], sigma_scale: {neural: 10}}  # + a range scale
  toa-isam2: {type: isam2, frontends: [toa]}                         # pseudo-ranges: mm-level where measured
  # both: the pseudo-ranges' precision, the neural ranges' absolute distance (their sigma scaled by 10, as
  # a learned range's slowly varying bias makes a lap of them at 2.5 Hz worth a few independent ones)
  fused-isam2: {type: isam2, calibration: scale, frontends: [neural, toa], sigma_scale: {neural: 10}}
truth: null                     # the true source (x, y), m, if known: errors are then reported
scoring:
  radius: 0.5                   # m
