# Levenberg-Marquardt batch reference over all measurements (backends/batch.py). Units: metres, radians.
type: batch
poses: known                  # known (the paper) | odometry (range-only SLAM, add_odometry())
initial_position: [1.0, 1.0]  # landmark prior mean, m (the paper's EKF initial state)
initial_covariance: [[1.0, 0.0], [0.0, 1.0]]  # landmark prior covariance, m^2
prior: true                   # add the landmark prior as a factor
robust: none                  # none | huber | cauchy | tukey
robust_param: null            # m-estimator k in sigmas; null: 1.345 / 2.3849 / 4.6851
calibration: none             # none | offset | scale | scale_offset (measured = scale * true + offset)
scale_prior_sigma: 0.2        # weak prior on scale around 1; null: none
offset_prior_sigma: 1.0       # weak prior on offset around 0, m; null: none
initial_pose: null            # odometry mode: start pose [x, y, theta]; null: first measurement's robot_pose
pose_prior_sigmas: [0.001, 0.001, 0.001]  # odometry mode: start-pose prior sigmas (m, m, rad)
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
