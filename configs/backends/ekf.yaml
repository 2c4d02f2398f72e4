# The paper's extended Kalman filter (Sec. III-C, eqs. 6-10) for static range-only landmarks.
# Every key is optional; these are the paper's values (Sec. IV-A). Units: metres, seconds.
type: ekf
initial_position: [1.0, 1.0]          # prior mean (x, y) of each new landmark, m
initial_covariance: [[1.0, 0.0],      # prior covariance, m² (symmetric positive definite)
                     [0.0, 1.0]]
process_noise: 0.0                    # random-walk rate, m²/s (0: static source, eq. 6)
gate: null                            # chi-square probability of a causal innovation gate, e.g. 0.997; null = off
