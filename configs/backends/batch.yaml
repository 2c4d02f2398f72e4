# Levenberg-Marquardt batch reference over all measurements (backends/batch.py). Units: metres, radians.
type: batch
poses: known                  # known (the paper; measurements in any time order) | odometry (range-only SLAM,
                              # add_odometry(); non-decreasing times)
initial_position: [1.0, 1.0]  # landmark prior mean with prior: true, and the estimate until multilateration, m
initial_covariance: [[1.0, 0.0], [0.0, 1.0]]  # landmark prior covariance (idem), m^2
prior: false                  # false: each landmark starts from its multilateration, no prior; true: add the prior
robust: none                  # none | huber | cauchy | tukey
robust_param: null            # m-estimator k in sigmas; null: 1.345 / 2.3849 / 4.6851
calibration: none             # none | offset | scale | scale_offset (measured = scale * true + offset)
scale_prior_sigma: 0.2        # weak prior on scale around 1; null: none
offset_prior_sigma: 1.0       # weak prior on offset around 0, m; null: none
initial_pose: null            # odometry mode: start pose [x, y, theta]; null: first measurement's robot_pose
pose_prior_sigmas: [0.001, 0.001, 0.001]  # odometry mode: start-pose prior sigmas (m, m, rad)
solve_interval: 0.0           # s of measurement time between solves; an update in between queues its
                              # measurement and returns the last solved estimate (0: solve every update)
min_spread: 0.05              # multilateration: sensor spread needed to initialise a landmark, m
max_condition: 10000.0        # multilateration: largest condition number accepted
max_iterations: 100           # LM iteration limit per solve
relative_tolerance: 1.0e-10   # LM relative error decrease to stop
absolute_tolerance: 1.0e-12   # LM absolute error decrease to stop
# pseudo-ranges (the toa front-end): each landmark's clock offset and drift and height difference are estimated
clock_drift_sigma_ppm: 200.0  # prior sigma of the clock drift, ppm of the speed of sound
clock_noise: 0.0              # random walk of the clock offset, m²/s (the smoothers take 0 only)
height_difference: null       # landmark-sensor height difference, m, when known; null: estimated
height_prior_sigma: 4.0       # prior sigma of the squared height difference around 0, m²
speed_of_sound: 343.0         # m/s, to report the drift in ppm
latency_sigma: 0.1            # prior sigma of the latency of the pseudo-ranges' time stamps against the poses, s
                              # (needs the sensor velocity); 0: no latency estimated
consistency: 0.999            # probability of the windowed innovation-consistency test (known poses); null: off
consistency_window: 50        # measurements per window of that test
consistency_inflation: true   # a rejected window's excess innovation variance inflates the reported covariance
                              # (the solution is unchanged); false: flag only
