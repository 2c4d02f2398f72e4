"""The EKF's consistency: where its linearisation holds, its covariance matches its actual errors.

Monte-Carlo runs draw the source from the filter's own prior, so the prior is true and the normalised
estimation error squared (NEES) e' P^-1 e of a consistent filter is chi-square with 2 degrees of freedom
at every step. A prior of 0.1 m about a source 2.5 m from the paper's circle keeps the range function
nearly linear over the prior's extent; far from that regime (the paper's 1 m prior) the EKF is known to
be overconfident, which is not asserted here.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from mono_ssl import build_backend

SOURCE_MEAN = (2.0, 2.5)  # the paper's Location A, m: the prior mean
N_RUNS = 200
N_RANGES = 300
STEPS = (10, 50, 300)  # ranges fused when the NEES is taken


def average_nees(trajectory, simulate_ranges, prior_sigma: float, sigma: float) -> dict[int, float]:
    """The EKF's NEES averaged over ``N_RUNS`` sources drawn from its prior, after each of ``STEPS`` ranges."""
    rng = np.random.default_rng(0)
    values: dict[int, list[float]] = {k: [] for k in STEPS}
    for run in range(N_RUNS):
        truth = np.asarray(SOURCE_MEAN) + prior_sigma * rng.standard_normal(2)
        ekf = build_backend({"type": "ekf", "initial_position": list(SOURCE_MEAN),
                             "initial_covariance": [[prior_sigma**2, 0.0], [0.0, prior_sigma**2]]})
        for k, m in enumerate(simulate_ranges(trajectory, truth, sigma=sigma, n=N_RANGES, seed=1000 + run), 1):
            estimate = ekf.update(m)
            if k in values:
                err = estimate.position - truth
                values[k].append(float(err @ np.linalg.solve(estimate.covariance, err)))
    return {k: float(np.mean(v)) for k, v in values.items()}


@pytest.mark.parametrize("sigma", [0.05, 0.1, 0.3])
def test_ekf_nees_is_chi_square_where_the_linearisation_holds(sigma, paper_circle, simulate_ranges, record_property):
    nees = average_nees(paper_circle, simulate_ranges, prior_sigma=0.1, sigma=sigma)
    # Two-sided 95 % interval of the mean of N_RUNS chi-square(2) draws: chi2(2 N_RUNS) / N_RUNS.
    low, high = chi2.ppf([0.025, 0.975], df=2 * N_RUNS) / N_RUNS
    print(f"\nekf, range sigma {sigma} m: average NEES " + ", ".join(f"{v:.2f} after {k}" for k, v in nees.items())
          + f" ({N_RUNS} runs; 95 % interval {low:.2f}..{high:.2f})")
    record_property("average_nees", nees)
    for k, value in nees.items():
        assert low <= value <= high, f"average NEES {value:.2f} after {k} ranges"
