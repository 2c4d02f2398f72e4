# Unscented Kalman filter (filterpy UnscentedKalmanFilter + MerweScaledSigmaPoints) for static
# range-only landmarks; same model and defaults as ekf.yaml. Units: metres, seconds.
type: ukf
initial_position: [1.0, 1.0]          # prior mean (x, y) of each new landmark, m
initial_covariance: [[1.0, 0.0],      # prior covariance, m² (symmetric positive definite)
                     [0.0, 1.0]]
process_noise: 0.0                    # random-walk rate, m²/s (0: static source, eq. 6)
gate: null                            # chi-square probability of a causal innovation gate, e.g. 0.997; null = off
# Sigma points: n + kappa = 3 for the 2-D state (Gaussian fourth moment), all weights positive;
# see backends/ukf.py for why not beta = 2 or filterpy's usual alpha = 1e-3.
alpha: 1.0
beta: 0.0
kappa: 1.0
# The predicted range: central = h(x̂), the range of the current estimate (the central sigma point), with the
# innovation and cross covariances from the sigma points; weighted = the textbook weighted sigma-point mean,
# which from the paper's wide prior over-predicts the range and stalls the filter (see backends/ukf.py).
predicted_range: central
# pseudo-ranges (the toa front-end): each landmark's clock offset and drift and height difference are estimated
clock_drift_sigma_ppm: 200.0          # prior sigma of the clock drift, ppm of the speed of sound
clock_noise: 0.0                      # random walk of the clock offset, m²/s
height_difference: null               # landmark-sensor height difference, m, when known; null: estimated
height_prior_sigma: 4.0               # prior sigma of the squared height difference around 0, m²
speed_of_sound: 343.0                 # m/s, to report the drift in ppm
latency_sigma: 0.1                    # prior sigma of the latency of the pseudo-ranges' time stamps against
                                      # the poses, s (needs the sensor velocity); 0: no latency estimated
