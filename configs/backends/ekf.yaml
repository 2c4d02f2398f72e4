# The paper's extended Kalman filter (Sec. III-C, eqs. 6-10) for static range-only landmarks.
# Every key is optional; these are the paper's values (Sec. IV-A), plus the consistency check (not in the
# paper; it changes only the reported covariance). Measurements must come in time order: sort a log by time
# first (an earlier one is refused). Units: metres, seconds.
type: ekf
initial_position: [1.0, 1.0]          # prior mean (x, y) of each new landmark, m (the paper's room); auto: start
                                      # each landmark from the fit of its first ranges that determine it. Use
                                      # auto for landmarks more than about a prior sigma from this mean.
initial_covariance: [[1.0, 0.0],      # prior covariance, m² (symmetric positive definite)
                     [0.0, 1.0]]
calibration: none                     # none: ranges are distances (the paper); scale: each landmark's ranges
                                      # are k times the distance, k estimated (prior N(1, 0.2²))
process_noise: 0.0                    # random-walk rate, m²/s (0: static source, eq. 6)
gate: null                            # chi-square probability of a causal innovation gate, e.g. 0.997; null = off
consistency: 0.999                    # probability of the windowed innovation-consistency test; null: off
consistency_window: 50                # measurements per window of that test
consistency_inflation: true           # a rejected window's excess innovation variance inflates the reported
                                      # covariance (the estimate is unchanged); false: flag only
# pseudo-ranges (the toa front-end): each landmark's clock offset and drift and height difference are estimated
clock_drift_sigma_ppm: 200.0          # prior sigma of the clock drift, ppm of the speed of sound
clock_noise: 0.0                      # random walk of the clock offset, m²/s
height_difference: null               # landmark-sensor height difference, m, when known; null: estimated
height_prior_sigma: 4.0               # prior sigma of the squared height difference around 0, m²
speed_of_sound: 343.0                 # m/s, to report the drift in ppm
latency_sigma: 0.1                    # prior sigma of the latency of the pseudo-ranges' time stamps against
                                      # the poses, s (needs the sensor velocity); 0: no latency estimated
