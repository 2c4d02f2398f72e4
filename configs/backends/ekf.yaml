# The paper's extended Kalman filter (Sec. III-C, eqs. 6-10) for static range-only landmarks.
# Every key is optional; these are the paper's values (Sec. IV-A). Units: metres, seconds.
type: ekf
initial_position: [1.0, 1.0]          # prior mean (x, y) of each new landmark, m
initial_covariance: [[1.0, 0.0],      # prior covariance, m² (symmetric positive definite)
                     [0.0, 1.0]]
process_noise: 0.0                    # random-walk rate, m²/s (0: static source, eq. 6)
gate: null                            # chi-square probability of a causal innovation gate, e.g. 0.997; null = off
# pseudo-ranges (the toa front-end): each landmark's clock offset and drift and height difference are estimated
clock_drift_sigma_ppm: 200.0          # prior sigma of the clock drift, ppm of the speed of sound
clock_noise: 0.0                      # random walk of the clock offset, m²/s
height_difference: null               # landmark-sensor height difference, m, when known; null: estimated
height_prior_sigma: 4.0               # prior sigma of the squared height difference around 0, m²
speed_of_sound: 343.0                 # m/s, to report the drift in ppm
latency_sigma: 0.1                    # prior sigma of the latency of the pseudo-ranges' time stamps against
                                      # the poses, s (needs the sensor velocity); 0: no latency estimated
