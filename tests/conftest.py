"""Shared test fixtures: simulated range measurements from a trajectory to a source."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from mono_ssl.geometry import sensor_positions
from mono_ssl.trajectories import Trajectory, circle
from mono_ssl.types import LandmarkId, RangeMeasurement

#: The paper's microphone offset on the robot (m).
SENSOR_OFFSET = (0.1, 0.0)


def make_ranges(trajectory: Trajectory, source: Sequence[float], sigma: float = 0.1, noise: float | None = None,
                n: int | None = None, seed: int | None = 0, offset: Sequence[float] = SENSOR_OFFSET,
                landmark: LandmarkId = 0) -> list[RangeMeasurement]:
    """Ranges from the sensor at ``offset`` on the robot to ``source`` (m) along ``trajectory``.

    ``n`` measurements evenly spaced in time over the trajectory (None: one per pose); Gaussian noise of
    standard deviation ``noise`` (m; default ``sigma``, 0 for exact ranges), clipped at 0; every
    measurement reports ``sigma`` (m). ``seed`` fixes the noise.
    """
    if n is None:
        times, poses = trajectory.times, trajectory.poses
    else:
        times = np.linspace(trajectory.times[0], trajectory.times[-1], n)
        poses = trajectory.at(times)
    true = np.linalg.norm(sensor_positions(poses, offset) - np.asarray(source, dtype=float), axis=1)
    noise = sigma if noise is None else noise
    ranges = np.maximum(true + noise * np.random.default_rng(seed).standard_normal(len(true)), 0.0)
    off = (float(offset[0]), float(offset[1]))
    return [RangeMeasurement(float(t), tuple(p), float(r), sigma, off, landmark)
            for t, p, r in zip(times, poses, ranges)]


@pytest.fixture(scope="session")
def simulate_ranges():
    """The :func:`make_ranges` function (a fixture, so that test modules need not import conftest)."""
    return make_ranges


@pytest.fixture(scope="session")
def paper_circle() -> Trajectory:
    """The paper's trajectory: a 1 m circle from the origin heading +x, counter-clockwise, 0.04 m/s, 10 Hz."""
    return circle()


@pytest.fixture
def one_torch_thread():
    """Run a test on one torch thread (the 2 CPU cores are shared; results must not depend on threading)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
