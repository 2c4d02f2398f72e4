"""The online pipeline, the oracle front-end, recording I/O, scoring and plots."""

from __future__ import annotations

import math

import numpy as np
import pytest

from frontends.base import SegmentContext
from frontends.oracle import OracleFrontend
from mono_ssl import (
    ConfigError,
    Estimate,
    MeasurementError,
    OnlineLocalizer,
    RangeMeasurement,
    UserError,
    build_backend,
    build_frontend,
)
from mono_ssl.io import read_poses, read_wav, write_poses_csv, yaw_from_quaternion
from mono_ssl.pipeline import RangeStream, localize_recording, replay
from mono_ssl.scoring import convergence_time, score_run, time_average
from mono_ssl.trajectories import Trajectory, circle

FS = 16000
SOURCE = (2.0, 2.5)
BACKENDS = ("ekf", "ukf", "isam2", "batch")


class RecordingBackend:
    """A stand-in backend that keeps every measurement it is given."""

    def __init__(self) -> None:
        self.measurements = []

    def update(self, m):
        self.measurements.append(m)
        return Estimate(np.zeros(2), np.eye(2), m.time)


def noise_audio(seconds: float, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, 0.1, int(round(seconds * FS)))


def oracle(**kwargs) -> OracleFrontend:
    return build_frontend({"type": "oracle", "source": list(SOURCE), "seed": 0, **kwargs})


def linear_poses(t_end: float, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """The robot at x = t m (1 m/s along x), y = 0, heading 0, sampled at ``rate`` Hz."""
    t = np.arange(0.0, t_end + 1e-9, 1.0 / rate)
    return t, np.column_stack([t, np.zeros_like(t), np.zeros_like(t)])


# --------------------------------------------------------------------------------------- convergence
@pytest.mark.parametrize("name", BACKENDS)
def test_oracle_pipeline_converges_with_each_backend(name):
    # Half a lap of the paper's circle driven at 0.4 m/s: 7.9 s of audio, 78 segments of 0.2 s.
    traj = circle(speed=0.4, laps=0.5)
    loc = OnlineLocalizer(oracle(noise_std=0.05), build_backend({"type": name}), window=0.2, hop=0.1,
                          sensor_offset=(0.1, 0.0))
    estimates = loc.run(noise_audio(traj.duration), traj.times, traj.poses)
    assert len(estimates) == loc.stats.measured == loc.stats.segments == 78
    assert all(b.time > a.time for a, b in zip(estimates, estimates[1:]))
    assert estimates[-1].error_to(SOURCE) < 0.1


def test_localize_recording_feeds_every_backend_the_same_measurements():
    traj = circle(speed=0.4, laps=0.5)
    backends = {"a": RecordingBackend(), "b": RecordingBackend(), "ekf": build_backend({"type": "ekf"})}
    result = localize_recording(oracle(), backends, noise_audio(traj.duration), FS, traj.times, traj.poses)
    assert backends["a"].measurements == backends["b"].measurements == result.measurements
    assert len(result.traces["ekf"].times) == len(result.measurements) == 78
    assert len(result.traces["ekf"].update_seconds) == 78 and result.report.complete


def test_several_frontends_run_side_by_side_and_each_backend_takes_the_ones_it_names():
    traj = circle(speed=0.4, laps=0.5)
    frontends = {"near": oracle(noise_std=0.01), "far": oracle(noise_std=0.01, bias=1.0)}
    backends = {"both": RecordingBackend(), "near-only": RecordingBackend(), "far-only": RecordingBackend()}
    result = localize_recording(frontends, backends, noise_audio(traj.duration), FS, traj.times, traj.poses,
                                routes={"near-only": ["near"], "far-only": ["far"]})
    assert set(result.reports) == {"near", "far"} and result.reports["far"].stats.measured == 78
    assert len(result.measurements) == len(result.sources) == 156
    times = [m.time for m in backends["both"].measurements]
    assert len(times) == 156 and times == sorted(times)  # merged in time order
    far = {id(m) for m, label in zip(result.measurements, result.sources) if label == "far"}
    assert all(id(m) in far for m in backends["far-only"].measurements)
    assert not any(id(m) in far for m in backends["near-only"].measurements)
    assert result.traces["far-only"].frontends == ("far",) and result.traces["both"].frontends == ("near", "far")
    with pytest.raises(MeasurementError, match=r"route of backend 'near-only': \['nope'\] must name one or more"):
        localize_recording(frontends, backends, noise_audio(1.0), FS, traj.times, traj.poses,
                           routes={"near-only": ["nope"]})


class GroupingBackend(RecordingBackend):
    """A stand-in that takes a segment's measurements together, and refuses any group holding a far one."""

    def __init__(self) -> None:
        super().__init__()
        self.groups = []

    def update_many(self, ms):
        if any(m.range > 10.0 for m in ms):
            raise MeasurementError("a far one")
        self.groups.append(list(ms))
        self.measurements.extend(ms)
        return Estimate(np.zeros(2), np.eye(2), ms[-1].time)


def test_a_backend_taking_several_frontends_gets_each_segments_measurements_together():
    traj = circle(speed=0.4, laps=0.5)
    frontends = {"near": oracle(noise_std=0.01), "far": oracle(noise_std=0.01, bias=1.0)}
    backends = {"one-by-one": RecordingBackend(), "grouped": GroupingBackend(),
                "isam2": build_backend({"type": "isam2"})}
    result = localize_recording(frontends, backends, noise_audio(traj.duration), FS, traj.times, traj.poses)
    grouped = backends["grouped"]
    assert len(grouped.groups) == 78 and all(len(g) == 2 for g in grouped.groups)
    assert all(a.time == b.time for a, b in grouped.groups)
    assert grouped.measurements == backends["one-by-one"].measurements == result.measurements
    # one estimate and one update time per segment
    assert len(result.traces["grouped"].times) == len(result.traces["isam2"].update_seconds) == 78
    assert result.traces["isam2"].times[-1] == result.measurements[-1].time
    # a refused group goes in one measurement at a time (this stand-in takes each of them then)
    far = {"near": oracle(noise_std=0.01), "far": oracle(noise_std=0.01, bias=20.0)}
    backends = {"grouped": GroupingBackend()}
    result = localize_recording(far, backends, noise_audio(traj.duration), FS, traj.times, traj.poses)
    assert backends["grouped"].groups == [] and len(backends["grouped"].measurements) == 156
    assert len(result.traces["grouped"].times) == 156


def test_a_frontend_run_every_k_segments_costs_a_kth_and_lands_on_the_others_segment_times():
    traj = circle(speed=0.4, laps=0.5)
    frontends = {"often": oracle(noise_std=0.01), "rare": CountingFrontend(noise_std=0.01)}
    backends = {"both": GroupingBackend(), "rare-only": RecordingBackend()}
    result = localize_recording(frontends, backends, noise_audio(traj.duration), FS, traj.times, traj.poses,
                                routes={"rare-only": ["rare"]}, every={"rare": 3})
    often, rare = result.reports["often"].stats, result.reports["rare"].stats
    assert (often.segments, rare.segments, sum(frontends["rare"].calls)) == (78, 26, 26)
    assert result.hops == 78
    often_times = [m.time for m, label in zip(result.measurements, result.sources) if label == "often"]
    rare_times = [m.time for m, label in zip(result.measurements, result.sources) if label == "rare"]
    assert rare_times == often_times[::3]  # the same sample positions: every third segment
    groups = backends["both"].groups
    # together where both ran (a lone measurement goes to update), 104 measurements in all
    assert len(groups) == 26 and all(len(g) == 2 and g[0].time == g[1].time for g in groups)
    assert len(backends["both"].measurements) == 104 and len(result.traces["both"].times) == 78
    assert len(backends["rare-only"].measurements) == 26 and len(result.traces["rare-only"].times) == 26
    with pytest.raises(MeasurementError, match=r"every: 'slow' is not one of the front-ends 'often', 'rare'"):
        localize_recording(frontends, backends, noise_audio(1.0), FS, traj.times, traj.poses, every={"slow": 2})
    for bad in (0, 1.5, True):
        with pytest.raises(MeasurementError, match=rf"every of front-end 'rare' must be a whole number of hops >= 1, "
                                                   rf"got {bad!r}"):
            localize_recording(frontends, backends, noise_audio(1.0), FS, traj.times, traj.poses, every={"rare": bad})


def test_a_stream_cut_every_k_hops_restarts_on_the_same_grid_after_a_gap():
    every1, every2 = RangeStream(CountingFrontend()), RangeStream(CountingFrontend(), every=2)
    # (the oracle ranges from the interpolated pose; only the segment times matter here)
    out = {1: [], 2: []}
    for stream, k in ((every1, 1), (every2, 2)):
        stream.feed_pose(0.0, (0, 0, 0))
        stream.feed_pose(10.0, (1, 0, 0))
        out[k] += stream.feed_audio(np.ones(16000), 0.0)  # 1 s: 9 segments, every other one at k = 2
        out[k] += stream.feed_audio(np.ones(8000), 2.0)  # after a gap: 4 segments from t = 2 s
    times1, times2 = [m.time for m in out[1]], [m.time for m in out[2]]
    assert len(times1) == 13 and times2 == times1[0:9:2] + times1[9::2]
    assert every2.stats.audio_gaps == 1 and every2.stats.segments == 7


def test_the_trace_of_a_smoother_solving_once_a_second_repeats_its_last_solved_estimate():
    traj = circle(speed=0.4, laps=0.5)
    backends = {"often": build_backend({"type": "isam2"}),
                "seldom": build_backend({"type": "isam2", "solve_interval": 1.0})}
    result = localize_recording(oracle(noise_std=0.05), backends, noise_audio(traj.duration), FS, traj.times,
                                traj.poses)
    often, seldom = result.traces["often"], result.traces["seldom"]
    assert len(seldom.times) == len(often.times) == len(seldom.update_seconds) == 78
    ready = [i for i, ok in enumerate(seldom.initialised) if ok]
    changes = [i for i in ready[1:] if seldom.times[i] != seldom.times[i - 1]]
    assert 0 < len(changes) <= (seldom.times[-1] - seldom.times[ready[0]]) / 1.0 + 1  # a new estimate per second
    for i in ready[1:]:
        if i not in changes:  # between solves: the last solved estimate, as it was
            assert np.array_equal(seldom.positions[i], seldom.positions[i - 1])
    assert np.hypot(*(backends["seldom"].estimate().position - often.positions[-1])) < 1e-3


def test_a_route_with_sigma_factors_scales_the_sigmas_its_backend_receives():
    traj = circle(speed=0.4, laps=0.5)
    frontends = {"near": oracle(noise_std=0.01, sigma=0.2), "far": oracle(noise_std=0.01, sigma=0.05)}
    backends = {"plain": RecordingBackend(), "scaled": RecordingBackend()}
    result = localize_recording(frontends, backends, noise_audio(traj.duration), FS, traj.times, traj.poses,
                                routes={"scaled": {"near": 10.0, "far": 1.0}})
    plain, scaled = backends["plain"].measurements, backends["scaled"].measurements
    assert len(plain) == len(scaled) == len(result.measurements) == 156
    for a, b, label in zip(plain, scaled, result.sources):
        assert b.sigma == pytest.approx(a.sigma * (10.0 if label == "near" else 1.0))
        assert (b.time, b.range, b.robot_pose) == (a.time, a.range, a.robot_pose)
    assert result.traces["scaled"].frontends == ("near", "far")
    with pytest.raises(MeasurementError, match=r"route of backend 'scaled': the sigma factor of front-end 'near' "
                                               r"must be a finite number > 0, got 0.0"):
        localize_recording(frontends, backends, noise_audio(1.0), FS, traj.times, traj.poses,
                           routes={"scaled": {"near": 0.0}})


def test_measurements_carry_the_sensor_velocity_from_the_poses():
    # the paper's circle at 0.4 m/s with the microphone 0.1 m ahead of the robot: the sensor moves on a
    # circle of radius sqrt(1 + 0.1²) at angular rate 0.4 rad/s, tangentially
    traj = circle(speed=0.4, laps=0.25)
    stream = RangeStream(oracle(), sensor_offset=(0.1, 0.0))
    out = list(replay(stream, noise_audio(traj.duration), traj.times, traj.poses))
    v = np.array([m.sensor_velocity for m in out])
    rel = np.array([m.sensor_xy for m in out]) - (0.0, 1.0)  # from the circle's centre
    np.testing.assert_allclose(np.hypot(*v.T), 0.4 * np.hypot(1.0, 0.1), rtol=5e-3)  # finite differences at 10 Hz
    np.testing.assert_allclose(np.sum(v * rel, axis=1), 0.0, atol=0.01)  # tangential, to half an interval
    assert RangeMeasurement(0.0, (0, 0, 0), 1.0, 0.1).sensor_velocity is None
    with pytest.raises(MeasurementError, match="sensor_velocity must be finite"):
        RangeMeasurement(0.0, (0, 0, 0), 1.0, 0.1, sensor_velocity=(np.nan, 0.0))


def test_a_pseudorange_frontend_makes_pseudorange_measurements():
    from frontends.base import RangeFrontend

    class Pseudo(RangeFrontend):
        def estimate(self, audio, fs, context=None):
            from mono_ssl.types import PSEUDORANGE, RangeEstimate

            return RangeEstimate(-3.0, 0.01, kind=PSEUDORANGE)  # a pseudo-range may be negative

    traj = circle(speed=0.4, laps=0.1)
    stream = RangeStream(Pseudo())
    out = list(replay(stream, noise_audio(traj.duration), traj.times, traj.poses))
    assert out and all(m.kind == "pseudorange" and m.range == -3.0 for m in out)


# --------------------------------------------------------------------------------- segments and poses
def test_segments_are_posed_at_their_centre_time():
    times, poses = linear_poses(3.0, rate=1.0)  # poses only every second: interpolation matters
    backend = RecordingBackend()
    loc = OnlineLocalizer(oracle(noise_std=0.0, sigma=0.1), backend, window=0.4, hop=0.25, sensor_offset=(0.0, 0.5))
    loc.run(noise_audio(2.0), times, poses, start_time=0.5)
    centres = [m.time for m in backend.measurements]
    # segment k covers [0.5 + 0.25 k, 0.9 + 0.25 k): centre 0.7 + 0.25 k
    np.testing.assert_allclose(centres, 0.7 + 0.25 * np.arange(len(centres)), atol=1e-12)
    assert len(centres) == 7  # floor((2.0 - 0.4) / 0.25) + 1
    for m in backend.measurements:
        np.testing.assert_allclose(m.robot_pose, (m.time, 0.0, 0.0), atol=1e-12)
        np.testing.assert_allclose(m.sensor_position, (m.time, 0.5), atol=1e-12)
        assert m.sensor_offset == (0.0, 0.5)
        # the oracle saw the sensor position of the segment's centre
        assert m.range == pytest.approx(math.hypot(m.time - SOURCE[0], 0.5 - SOURCE[1]), abs=1e-12)


def test_pose_interpolation_matches_the_geometry_module():
    from mono_ssl.geometry import interpolate_poses

    traj = circle(speed=0.4, laps=1.0, rate=3.0)  # sparse poses; the heading wraps through +-pi
    backend = RecordingBackend()
    OnlineLocalizer(oracle(), backend, window=0.3, hop=0.07).run(noise_audio(traj.duration), traj.times, traj.poses)
    times = np.array([m.time for m in backend.measurements])
    assert len(times) > 200 and np.ptp([m.robot_pose[2] for m in backend.measurements]) > 6.0
    expected = interpolate_poses(traj.times, traj.poses, times)
    np.testing.assert_allclose([m.robot_pose for m in backend.measurements], expected, atol=1e-9)


def test_heading_is_interpolated_across_the_wrap():
    backend = RecordingBackend()
    stream = OnlineLocalizer(oracle(), backend, window=0.2, hop=0.2)
    stream.feed_pose(0.0, (0.0, 0.0, math.pi - 0.1))
    stream.feed_pose(0.2, (0.0, 0.0, -math.pi + 0.1))  # +0.2 rad through the +-pi seam
    stream.feed_audio(noise_audio(0.2), 0.0)
    (m,) = backend.measurements
    assert abs(abs(m.robot_pose[2]) - math.pi) < 1e-9  # halfway is pi, not 0


def test_chunk_size_does_not_change_the_measurements():
    traj = circle(speed=0.4, laps=0.1)
    audio = noise_audio(traj.duration)
    runs = []
    for chunk in (1.0 / FS * 7, 0.013, 0.1, 0.77, traj.duration):
        backend = RecordingBackend()
        OnlineLocalizer(oracle(), backend).run(audio, traj.times, traj.poses, chunk_seconds=chunk)
        runs.append(backend.measurements)
    assert len(runs[0]) == 15
    assert all(r == runs[0] for r in runs[1:])


class CountingFrontend(OracleFrontend):
    """The oracle, counting how it was called and optionally failing on the n-th call."""

    def __init__(self, fail_on_call: int | None = None, **kwargs) -> None:
        super().__init__(source=SOURCE, seed=0, **kwargs)
        self.calls: list[int] = []
        self.fail_on_call = fail_on_call

    def _count(self, n: int) -> None:
        self.calls.append(n)
        if self.fail_on_call is not None and len(self.calls) == self.fail_on_call:
            raise MeasurementError("front-end failure")

    def estimate(self, audio, fs, context=None):
        self._count(1)
        return super().estimate(audio, fs, context)

    def estimate_batch(self, segments, fs, contexts=None):
        self._count(len(segments))
        return [OracleFrontend.estimate(self, a, fs, c) for a, c in zip(segments, contexts)]


def test_segments_ready_together_go_to_the_front_end_in_batches():
    traj = circle(speed=0.4, laps=0.5)
    audio = noise_audio(traj.duration)
    online, batched = RecordingBackend(), RecordingBackend()
    one = CountingFrontend()
    OnlineLocalizer(one, online).run(audio, traj.times, traj.poses)  # one segment per 0.1 s chunk
    many = CountingFrontend()
    OnlineLocalizer(many, batched, max_batch=32).run(audio, traj.times, traj.poses, chunk_seconds=traj.duration)
    assert one.calls == [1] * 78
    assert many.calls == [32, 32, 14]
    assert batched.measurements == online.measurements


def test_a_failing_front_end_leaves_the_segments_queued():
    loc2 = OnlineLocalizer(CountingFrontend(fail_on_call=1), RecordingBackend())
    loc2.feed_pose(0.0, (0.0, 0.0, 0.0))
    loc2.feed_audio(noise_audio(0.5), 0.0)
    with pytest.raises(MeasurementError, match="front-end failure"):
        loc2.feed_pose(1.0, (1.0, 0.0, 0.0))
    assert loc2.stream.waiting == 4 and loc2.stats.measured == 0
    assert len(loc2.feed_pose(1.1, (1.1, 0.0, 0.0))) == 4  # retried with the next pose


def test_a_backend_error_skips_that_measurement_only():
    from mono_ssl.errors import EstimationError

    class Flaky(RecordingBackend):
        def update(self, m):
            if len(self.measurements) == 2 and not getattr(self, "failed", False):
                self.failed = True
                raise EstimationError("indeterminate system")
            return super().update(m)

    backend = Flaky()
    loc = OnlineLocalizer(oracle(), backend)
    times, poses = linear_poses(1.0, rate=10.0)
    estimates = loc.run(noise_audio(1.0), times, poses, chunk_seconds=1.0)
    assert loc.backend_failures == 1 and loc.last_backend_error == "indeterminate system"
    assert len(estimates) == len(backend.measurements) == 8  # 9 segments, the third refused
    assert [round(m.time, 6) for m in backend.measurements] == [0.1, 0.2, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]


def test_jittered_chunk_stamps_keep_the_sample_clock():
    backend = RecordingBackend()
    loc = OnlineLocalizer(oracle(), backend, time_tolerance=0.02)
    times, poses = linear_poses(3.0, rate=10.0)
    for t, p in zip(times, poses):
        loc.feed_pose(t, p)
    jitter = np.random.default_rng(2).uniform(-0.008, 0.008, 20)
    for k in range(20):
        loc.feed_audio(noise_audio(0.1, seed=k), 0.1 * k + jitter[k])
    assert loc.stats.audio_gaps == 0 and loc.stats.segments == 19
    np.testing.assert_allclose([m.time for m in backend.measurements], 0.1 + 0.1 * np.arange(19) + jitter[0],
                               atol=1e-9)


def test_max_wait_drops_segments_that_wait_too_long():
    loc = OnlineLocalizer(oracle(), RecordingBackend(), max_wait=0.45)
    loc.feed_audio(noise_audio(2.0), 0.0)  # centres 0.1 .. 1.9, newest audio at 2.0 s
    assert loc.stream.waiting == 5  # centres 1.5 .. 1.9 have waited at most 0.45 s after their window ended
    assert loc.stats.without_pose == 14
    loc.feed_pose(0.0, (0.0, 0.0, 0.0))
    loc.feed_pose(2.0, (2.0, 0.0, 0.0))
    assert loc.stats.measured == 5 and loc.close().unposed_times[0] == pytest.approx(0.1)


def test_rejected_segments_are_skipped_and_counted():
    audio = noise_audio(3.0)
    audio[int(1.0 * FS):int(1.6 * FS)] = 0.0  # 0.6 s of silence: segments [1.0, 1.2) .. [1.4, 1.6) are all-zero
    times, poses = linear_poses(3.0, rate=10.0)
    backend = RecordingBackend()
    loc = OnlineLocalizer(oracle(), backend, window=0.2, hop=0.1)
    estimates = loc.run(audio, times, poses)
    assert loc.stats.segments == 29
    assert loc.stats.rejected == 5  # starts 1.0, 1.1, 1.2, 1.3, 1.4 s
    assert loc.stats.measured == len(estimates) == len(backend.measurements) == 24
    fed = {round(m.time, 6) for m in backend.measurements}
    assert not fed & {1.1, 1.2, 1.3, 1.4, 1.5}  # never fed as a zero range
    assert all(m.range > 0.5 for m in backend.measurements)


def test_segments_wait_for_late_poses_and_come_out_in_order():
    backend = RecordingBackend()
    loc = OnlineLocalizer(oracle(), backend, window=0.2, hop=0.1)
    assert loc.feed_audio(noise_audio(1.0), 10.0) == []  # no pose yet: 9 segments wait
    assert loc.stream.waiting == 9
    assert loc.feed_pose(10.0, (0.0, 0.0, 0.0)) == []  # centres are 10.1 .. 10.9 s: still waiting
    new = loc.feed_pose(10.55, (0.55, 0.0, 0.0))
    assert [round(e.time, 6) for e in new] == [10.1, 10.2, 10.3, 10.4, 10.5]
    assert loc.stream.waiting == 4
    new = loc.feed_pose(11.0, (1.0, 0.0, 0.0))
    assert [round(e.time, 6) for e in new] == [10.6, 10.7, 10.8, 10.9]
    np.testing.assert_allclose([m.robot_pose[0] for m in backend.measurements], np.arange(1, 10) / 10, atol=1e-9)
    assert loc.close().complete


def test_stream_end_reports_segments_without_a_pose():
    backend = RecordingBackend()
    loc = OnlineLocalizer(oracle(), backend, window=0.2, hop=0.1)
    loc.feed_pose(0.0, (0.0, 0.0, 0.0))
    loc.feed_pose(0.45, (0.45, 0.0, 0.0))
    loc.feed_audio(noise_audio(1.0), 0.0)  # centres 0.1 .. 0.9; poses reach 0.45 s
    report = loc.close()
    assert loc.stats.measured == 4 and loc.stats.without_pose == 5
    np.testing.assert_allclose(report.unposed_times, [0.5, 0.6, 0.7, 0.8, 0.9], atol=1e-9)
    assert not report.complete
    assert "5 without a pose" in report.summary()
    with pytest.raises(MeasurementError, match="the stream is closed"):
        loc.feed_pose(1.0, (0.0, 0.0, 0.0))


def test_segments_before_the_first_pose_are_reported_not_extrapolated():
    backend = RecordingBackend()
    loc = OnlineLocalizer(oracle(), backend, window=0.2, hop=0.1)
    loc.feed_audio(noise_audio(1.0), 0.0)
    loc.feed_pose(0.35, (0.0, 0.0, 0.0))
    loc.feed_pose(2.0, (1.0, 0.0, 0.0))
    report = loc.close()
    np.testing.assert_allclose(report.unposed_times, [0.1, 0.2, 0.3], atol=1e-9)
    assert [round(m.time, 6) for m in backend.measurements] == [0.4, 0.5, 0.6, 0.7, 0.8, 0.9]


@pytest.mark.parametrize(
    ("time", "pose", "message"),
    [
        (1.0, (0.0, float("nan"), 0.0), "pose at t=1.000000 s must be finite"),
        (float("inf"), (0.0, 0.0, 0.0), "pose time must be finite"),
        (0.5, (0.0, 0.0, 0.0), "pose time went backwards or repeated: t=0.500000 s after t=1.000000 s"),
        (1.0, (0.0, 0.0, 0.0), "pose time went backwards or repeated"),
        (2.0, (0.0, 0.0), "pose must have 3 elements"),
        (2.0, "abc", "pose must be"),
    ],
)
def test_bad_poses_are_rejected_and_leave_the_stream_unchanged(time, pose, message):
    backend = RecordingBackend()
    loc = OnlineLocalizer(oracle(), backend)
    loc.feed_pose(0.0, (0.0, 0.0, 0.0))
    loc.feed_pose(1.0, (1.0, 0.0, 0.0))
    with pytest.raises(MeasurementError, match=message.replace("(", r"\(")):
        loc.feed_pose(time, pose)
    loc.feed_audio(noise_audio(0.2), 0.0)
    assert backend.measurements[0].robot_pose == pytest.approx((0.1, 0.0, 0.0))


def test_bad_audio_chunks_are_rejected():
    loc = OnlineLocalizer(oracle(), RecordingBackend())
    for index, value in ((7, np.nan), (9, -np.inf), (1599, np.inf)):
        bad = noise_audio(0.1)
        bad[index] = value
        with pytest.raises(MeasurementError, match=f"non-finite sample at index {index} "):
            loc.feed_audio(bad, 0.0)
    assert loc.stream.audio_end_time is None  # nothing was kept
    huge = np.full(1600, 1e308)  # finite, however large
    loc.feed_audio(huge, 0.0)
    assert loc.stream.audio_end_time == pytest.approx(0.1)
    loc = OnlineLocalizer(oracle(), RecordingBackend())
    with pytest.raises(MeasurementError, match=r"must be 1-D \(mono\), got shape \(1600, 2\)"):
        loc.feed_audio(np.zeros((1600, 2)), 0.0)
    loc.feed_audio(noise_audio(0.5), 0.0)
    with pytest.raises(MeasurementError, match="audio chunk starts at t=0.300000 s, before the end"):
        loc.feed_audio(noise_audio(0.1), 0.3)
    assert loc.stream.audio_end_time == pytest.approx(0.5)


def test_an_audio_gap_restarts_the_segmenting():
    backend = RecordingBackend()
    loc = OnlineLocalizer(oracle(), backend, window=0.2, hop=0.1)
    times, poses = linear_poses(5.0, rate=10.0)
    for t, p in zip(times, poses):
        loc.feed_pose(t, p)
    loc.feed_audio(noise_audio(0.5), 0.0)  # centres 0.1 .. 0.4
    loc.feed_audio(noise_audio(0.3), 2.0)  # 1.5 s gap: centres 2.1, 2.2 (nothing spans the gap)
    assert loc.stats.audio_gaps == 1
    np.testing.assert_allclose([m.time for m in backend.measurements], [0.1, 0.2, 0.3, 0.4, 2.1, 2.2], atol=1e-9)


def test_bad_pipeline_arguments():
    with pytest.raises(MeasurementError, match="window must be finite and > 0 s, got -0.2"):
        RangeStream(oracle(), window=-0.2)
    with pytest.raises(MeasurementError, match="fs must be a positive integer in Hz, got 0"):
        RangeStream(oracle(), fs=0)
    with pytest.raises(MeasurementError, match="sensor_offset must be two finite numbers"):
        RangeStream(oracle(), sensor_offset=(0.0, float("nan")))
    with pytest.raises(MeasurementError, match="backend must have an update"):
        OnlineLocalizer(oracle(), object())
    with pytest.raises(MeasurementError, match="landmark must be an int or a str"):
        RangeStream(oracle(), landmark=1.5)


def test_replay_yields_what_the_stream_returns():
    traj = circle(speed=0.4, laps=0.1)
    stream = RangeStream(oracle(), hop=0.1, window=0.2)
    out = list(replay(stream, noise_audio(traj.duration), traj.times, traj.poses))
    assert len(out) == stream.stats.measured == 15
    assert out[0].sensor_offset == (0.0, 0.0) and out[0].landmark == 0


# ------------------------------------------------------------------------------------------- oracle
def test_oracle_noise_bias_scale_and_outliers():
    rng = np.random.default_rng(1)
    sensors = rng.uniform(-1, 1, (4000, 2))
    true = np.hypot(sensors[:, 0] - SOURCE[0], sensors[:, 1] - SOURCE[1])
    audio = noise_audio(0.2)

    def ranges(fe):
        return np.array([fe.estimate(audio, FS, SegmentContext(0.0, tuple(s))).range for s in sensors])

    err = ranges(oracle(noise_std=0.1, bias=0.2, scale_error=0.05)) - (1.05 * true + 0.2)
    assert abs(err.mean()) < 0.01 and 0.095 < err.std() < 0.105
    exact = ranges(oracle(noise_std=0.0, sigma=0.3))
    np.testing.assert_allclose(exact, true, atol=1e-12)
    out = ranges(oracle(noise_std=0.0, sigma=0.3, outlier_rate=0.2, outlier_range=[5.0, 6.0]))
    outliers = out >= 5.0
    assert 0.17 < outliers.mean() < 0.23
    np.testing.assert_allclose(out[~outliers], true[~outliers], atol=1e-12)
    est = oracle(noise_std=0.0, sigma=0.3).estimate(audio, FS, SegmentContext(0.0, (0.0, 0.0)))
    assert est.sigma == 0.3
    assert oracle(noise_std=0.07).estimate(audio, FS, SegmentContext(0.0, (0.0, 0.0))).sigma == 0.07


def test_oracle_is_seeded_and_rejects_silence():
    ctx = SegmentContext(0.0, (0.0, 0.0))
    audio = noise_audio(0.2)
    a = [oracle(seed=3).estimate(audio, FS, ctx).range for _ in range(3)]
    assert a == [oracle(seed=3).estimate(audio, FS, ctx).range for _ in range(3)]
    assert oracle().estimate(np.zeros(3200), FS, ctx) is None
    with pytest.raises(MeasurementError, match="needs context.sensor_position"):
        oracle().estimate(audio, FS, None)
    with pytest.raises(MeasurementError, match="audio segment is empty"):
        oracle().estimate(np.zeros(0), FS, ctx)


@pytest.mark.parametrize(
    ("config", "message"),
    [
        ({"type": "oracle"}, "missing required key 'source'"),
        ({"type": "oracle", "source": [1.0]}, "key 'source' of type 'oracle' must be a list of 2 numbers"),
        ({"type": "oracle", "source": [0, 0], "outlier_rate": 1.5}, "'outlier_rate' of type 'oracle' must be in"),
        ({"type": "oracle", "source": [0, 0], "noise_std": -1}, "'noise_std' of type 'oracle' must be >= 0"),
        ({"type": "oracle", "source": [0, 0], "noise_std": 0}, "the oracle needs a reported sigma > 0 m"),
        ({"type": "oracle", "source": [0, 0], "outlier_range": [3, 1]}, "must be 0 <= min <= max"),
        ({"type": "oracle", "source": [0, 0], "noise": 1}, "unknown key 'noise' for type 'oracle'"),
    ],
)
def test_oracle_config_errors(config, message):
    with pytest.raises((ConfigError, MeasurementError), match=message):
        build_frontend(config)


# ----------------------------------------------------------------------------------------------- io
def test_pose_csv_round_trip_and_tum(tmp_path):
    traj = circle(laps=0.05)
    write_poses_csv(tmp_path / "p.csv", traj.times, traj.poses)
    back = read_poses(tmp_path / "p.csv")
    np.testing.assert_array_equal(back.times, traj.times)
    np.testing.assert_array_equal(back.poses, traj.poses)
    # columns in another order, extra column, comments
    (tmp_path / "q.csv").write_text("# from a robot\ntheta,y,x,time,extra\n0.5,2,1,0.0,9\n0.6,2.5,1.5,0.1,9\n")
    q = read_poses(tmp_path / "q.csv")
    np.testing.assert_allclose(q.poses, [[1, 2, 0.5], [1.5, 2.5, 0.6]])
    yaw = 2.5
    lines = [f"{t} {t} 0.5 0.2 0 0 {math.sin(yaw / 2)} {math.cos(yaw / 2)}" for t in (1.0, 1.1)]
    (tmp_path / "p.tum").write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(lines) + "\n")
    tum = read_poses(tmp_path / "p.tum")
    np.testing.assert_allclose(tum.poses, [[1.0, 0.5, yaw], [1.1, 0.5, yaw]], atol=1e-12)
    assert yaw_from_quaternion(0, 0, math.sin(-0.4), math.cos(-0.4)) == pytest.approx(-0.8)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("time,x,y\n0,1,2\n", "must name the columns time, x, y, theta; missing theta"),
        ("time,x,y,theta\n0,1,2,0\n0,1,2,0\n", r"p.csv:3: pose times must increase strictly"),
        ("time,x,y,theta\n0,1,abc,0\n", r"p.csv:2: column 'y' must be a number, got 'abc'"),
        ("time,x,y,theta\n0,1,nan,0\n", r"p.csv:2: column 'y' must be finite"),
        ("time,x,y,theta\n", "no poses in the file"),
        ("", "empty poses file"),
    ],
)
def test_bad_pose_files(tmp_path, text, message):
    (tmp_path / "p.csv").write_text(text)
    with pytest.raises(MeasurementError, match=message):
        read_poses(tmp_path / "p.csv")


def test_bad_tum_and_missing_files(tmp_path):
    (tmp_path / "p.txt").write_text("1.0 0 0 0 0 0 0\n")
    with pytest.raises(MeasurementError, match=r"p.txt:1: a TUM line has 8 numbers"):
        read_poses(tmp_path / "p.txt")
    with pytest.raises(UserError, match="poses file not found"):
        read_poses(tmp_path / "missing.csv")
    with pytest.raises(ConfigError, match="poses format must be one of auto, csv, tum"):
        read_poses(tmp_path / "p.txt", format="bag")


def test_wav_channel_selection(tmp_path):
    import soundfile as sf

    data = np.stack([np.full(1600, 0.25), np.full(1600, -0.5)], axis=1)
    sf.write(tmp_path / "two.wav", data, FS, subtype="FLOAT")
    audio, fs = read_wav(tmp_path / "two.wav", channel=1)
    assert fs == FS and audio.shape == (1600,) and np.all(audio == -0.5)
    with pytest.raises(ConfigError, match="audio channel 2 does not exist .* it has 2 channels"):
        read_wav(tmp_path / "two.wav", channel=2)
    (tmp_path / "bad.wav").write_bytes(b"RIFF1234WAVEjunk")
    with pytest.raises(MeasurementError, match="not a readable audio file"):
        read_wav(tmp_path / "bad.wav")
    with pytest.raises(UserError, match="audio file not found"):
        read_wav(tmp_path / "none.wav")


# ------------------------------------------------------------------------------------------ scoring
def test_scoring_metrics():
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    err = np.array([2.0, 0.4, 0.6, 0.3, 0.2])  # enters 0.5 m at t=1, leaves at t=2, stays from t=3
    assert convergence_time(t, err, 0.5) == 3.0
    assert convergence_time(t, err, 0.5, start_time=-1.0) == 4.0
    assert convergence_time(t, err, 0.1) is None
    assert convergence_time(t, err, 3.0) == 0.0
    assert time_average(t, err) == pytest.approx((1.2 + 0.5 + 0.45 + 0.25) / 4)
    assert time_average([0.0, 1.0, 10.0], [1.0, 1.0, 0.0]) == pytest.approx((1.0 + 4.5) / 10)
    positions = np.column_stack([2.0 + err, np.full(5, 2.5)])
    score = score_run(t, positions, SOURCE, covariances=np.tile(np.eye(2) * 0.04, (5, 1, 1)),
                      update_seconds=[1e-5] * 5)
    assert score.final_error_m == pytest.approx(0.2) and score.median_error_m == pytest.approx(0.4)
    assert score.final_nees == pytest.approx(1.0) and score.final_sigma_m == pytest.approx(0.2)
    assert score.update_cost_us == pytest.approx(10.0) and score.updates == 5
    with pytest.raises(MeasurementError, match="cannot score a run without estimates"):
        score_run([], np.zeros((0, 2)), SOURCE)


def test_score_run_calls_a_run_inconsistent_beyond_the_nees_bound():
    from mono_ssl.scoring import NEES_BOUND

    assert NEES_BOUND == pytest.approx(-2.0 * math.log(0.01))  # the chi-square(2) 99 % quantile, 9.21
    t, positions = np.array([0.0, 1.0]), np.array([[2.0, 2.5], [2.3, 2.5]])  # 0.3 m off at the end
    honest = score_run(t, positions, SOURCE, covariances=np.tile(np.eye(2) * 0.01, (2, 1, 1)))
    assert honest.final_nees == pytest.approx(9.0) and honest.consistent is True  # 9.0 <= 9.21
    overconfident = score_run(t, positions, SOURCE, covariances=np.tile(np.eye(2) * 0.0097, (2, 1, 1)))
    assert overconfident.final_nees > NEES_BOUND and overconfident.consistent is False
    assert score_run(t, positions, SOURCE).consistent is None  # no covariance, no verdict


def test_plots_write_pngs(tmp_path):
    from mono_ssl import plots

    ring = plots.ellipse_points((1.0, 2.0), [[4.0, 0.0], [0.0, 1.0]], n_sigma=2.0, n=400)
    assert ring[:, 0].max() == pytest.approx(5.0, abs=1e-3) and ring[:, 1].max() == pytest.approx(4.0, abs=1e-3)
    traj = Trajectory([0.0, 1.0, 2.0], [[0, 0, 0], [1, 0, 0], [1, 1, 0]])
    paths = [
        plots.plot_trajectory(tmp_path / "t.png", traj.poses[:, :2], {"ekf": ((2, 2.4), np.eye(2) * 0.01)},
                              truth=SOURCE, tracks={"ekf": [(1, 1), (2, 2.4)]}),
        plots.plot_error_vs_time(tmp_path / "e.png", {"ekf": ([0, 1, 2], [1.0, 0.5, 0.1])}),
        plots.plot_boxes(tmp_path / "b.png", {"0.2 s": {"ekf": [0.1, 0.2, 0.3], "ukf": [0.2]}, "0.4 s": {}}),
    ]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000


def test_a_stream_refuses_a_frontend_without_the_rangefrontend_methods_and_a_result_of_another_type():
    class EstimateOnly:
        def estimate(self, audio, fs, context=None):
            return None

    with pytest.raises(MeasurementError, match="frontend must have the RangeFrontend methods estimate"):
        RangeStream(EstimateOnly())
    from frontends.base import RangeFrontend

    class Tuples(RangeFrontend):
        def estimate(self, audio, fs, context=None):
            return (1.0, 0.1)  # not a RangeEstimate

    traj = circle(speed=0.4, laps=0.1)
    with pytest.raises(MeasurementError, match="the front-end returned tuple; expected a RangeEstimate or None"):
        list(replay(RangeStream(Tuples()), noise_audio(traj.duration), traj.times, traj.poses))
