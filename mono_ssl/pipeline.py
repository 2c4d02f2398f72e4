"""The online pipeline: a live audio stream and robot poses in, position estimates out.

Two layers:

* :class:`RangeStream` cuts the audio into overlapping segments (``window`` seconds every ``hop``
  seconds), waits until the robot pose at each segment's centre time can be interpolated, runs the
  front-end and returns :class:`~mono_ssl.types.RangeMeasurement` objects, in time order.
* :class:`OnlineLocalizer` is a :class:`RangeStream` feeding one backend; it returns
  :class:`~mono_ssl.types.Estimate` objects.

:class:`MultiStream` runs several front-ends on the same segments; :func:`localize_recording` runs one
pass of the front-end(s) over a whole recording and feeds several backends side by side, each the
measurements of the front-ends it names (what the demo and the comparison do), timing every update.

Times are seconds on the poses' clock, positions metres, angles radians.
"""

from __future__ import annotations

import bisect
import math
import time as _time
from collections import deque
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .errors import MeasurementError, MonoSSLError
from .types import (
    Estimate,
    LandmarkId,
    RangeEstimate,
    RangeMeasurement,
    SegmentContext,
    finite_float,
    rotated_offset,
)


@dataclass
class StreamStats:
    """Counters of a :class:`RangeStream` (all counts are segments unless named otherwise)."""

    segments: int = 0  #: full windows cut from the audio
    measured: int = 0  #: turned into range measurements
    rejected: int = 0  #: the front-end returned None (no usable signal); skipped, never fed as zero
    without_pose: int = 0  #: dropped because no pose could be interpolated at their centre time
    audio_gaps: int = 0  #: chunks that started later than the previous chunk's end (buffer restarted)
    frontend_seconds: float = 0.0  #: wall time spent in the front-end, s

    def as_dict(self) -> dict[str, Any]:
        return {"segments": self.segments, "measured": self.measured, "rejected": self.rejected,
                "without_pose": self.without_pose, "audio_gaps": self.audio_gaps,
                "frontend_seconds": self.frontend_seconds}


@dataclass(frozen=True)
class StreamReport:
    """What :meth:`RangeStream.close` reports: the counters and the centre times (s) of the segments
    that never got a pose (waiting when the stream ended, or before the first pose)."""

    stats: StreamStats
    unposed_times: tuple[float, ...]

    @property
    def complete(self) -> bool:
        """True when every segment got a pose."""
        return not self.unposed_times

    def summary(self) -> str:
        s = self.stats
        text = (f"{s.segments} segments: {s.measured} measured, {s.rejected} rejected by the front-end, "
                f"{s.without_pose} without a pose")
        if self.unposed_times:
            text += (f" (centre times {self.unposed_times[0]:.3f}..{self.unposed_times[-1]:.3f} s)")
        return text


#: Pose buffer length from which poses older than the next segment's centre are dropped (trimming a short
#: buffer at every drain would cost more than it frees).
POSE_TRIM_LENGTH = 256


@dataclass(frozen=True)
class _Segment:
    centre: float
    audio: np.ndarray


def check_every(every: Any, owner: str = "every") -> int:
    """``every`` (segments per front-end run) as an int >= 1; MeasurementError naming ``owner`` otherwise."""
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise MeasurementError(f"{owner} must be a whole number of hops >= 1, got {every!r}")
    return int(every)


def _check_positive(name: str, value: Any) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise MeasurementError(f"{name} must be a number of seconds, got {value!r}") from None
    if not (math.isfinite(out) and out > 0):
        raise MeasurementError(f"{name} must be finite and > 0 s, got {value!r}")
    return out


class RangeStream:
    """Audio chunks + timestamped poses -> range measurements, online.

    ``fs`` is the audio sampling rate (Hz); ``window`` and ``hop`` are the segment length and the
    spacing of segment starts (s); ``sensor_offset`` is the microphone's ``(x, y)`` in the robot frame
    (m); ``landmark`` is the id the measurements carry. The first audio chunk's ``start_time`` anchors
    the sample clock: sample ``n`` is at ``t0 + n / fs``. A chunk starting within ``time_tolerance``
    seconds of the previous chunk's end continues the clock (time stamps jitter); a later one is a gap
    (the buffer restarts there); an earlier one is an error. ``max_wait`` (s, None: unbounded) drops
    segments that have waited for their pose longer than that much newer audio. Segments that become
    ready together (a long chunk, late poses) reach the front-end's ``estimate_batch`` in groups of at most
    ``max_batch``; one ready segment goes to ``estimate``. ``every = k`` cuts a segment only every ``k`` hops
    (at the same sample positions as every ``k``-th segment of a stream with ``every = 1``): a front-end
    whose consecutive outputs are strongly correlated costs ``1 / k`` as much and says nearly as much.
    """

    def __init__(self, frontend: Any, fs: int = 16000, window: float = 0.2, hop: float = 0.1,
                 sensor_offset: Sequence[float] = (0.0, 0.0), landmark: LandmarkId = 0,
                 time_tolerance: float = 0.02, max_wait: float | None = None, max_batch: int = 64,
                 every: int = 1) -> None:
        if not (callable(getattr(frontend, "estimate", None)) and callable(getattr(frontend, "estimate_batch", None))):
            raise MeasurementError(f"frontend must have the RangeFrontend methods estimate(audio, fs, context) and "
                                   f"estimate_batch(segments, fs, contexts), got {type(frontend).__name__}")
        if isinstance(fs, bool) or not isinstance(fs, (int, np.integer)) or fs <= 0:
            raise MeasurementError(f"fs must be a positive integer in Hz, got {fs!r}")
        self.frontend = frontend
        self.fs = int(fs)
        self.window = _check_positive("window", window)
        self.hop = _check_positive("hop", hop)
        self.every = check_every(every)
        self._win_n = int(round(self.window * self.fs))
        self._hop_n = int(round(self.hop * self.fs))
        if self._win_n < 1 or self._hop_n < 1:
            raise MeasurementError(f"window ({window} s) and hop ({hop} s) must each span at least one sample "
                                   f"at fs={fs} Hz")
        self._hop_n *= self.every
        offset = np.asarray(sensor_offset, dtype=float)
        if offset.shape != (2,) or not np.all(np.isfinite(offset)):
            raise MeasurementError(f"sensor_offset must be two finite numbers (m), got {sensor_offset!r}")
        self.sensor_offset = (float(offset[0]), float(offset[1]))
        # A RangeMeasurement validates the landmark id; build one now so a bad id fails here.
        self.landmark = RangeMeasurement(0.0, (0.0, 0.0, 0.0), 0.0, 1.0, landmark=landmark).landmark
        tol = float(time_tolerance)
        if not (math.isfinite(tol) and tol >= 0):
            raise MeasurementError(f"time_tolerance must be finite and >= 0 s, got {time_tolerance!r}")
        self.time_tolerance = tol
        self.max_wait = None if max_wait is None else _check_positive("max_wait", max_wait)
        if isinstance(max_batch, bool) or not isinstance(max_batch, int) or max_batch < 1:
            raise MeasurementError(f"max_batch must be an integer >= 1, got {max_batch!r}")
        self.max_batch = max_batch
        self.stats = StreamStats()
        self._closed = False
        # audio: buffer[0] is sample number self._buf_start on the clock anchored at self._t0
        self._t0: float | None = None
        self._buf = np.zeros(0)
        self._buf_start = 0
        self._next_start = 0  # sample number of the next segment's first sample
        self._pending: deque[_Segment] = deque()
        self._unposed: list[float] = []
        # poses: parallel lists, times strictly increasing
        self._pose_times: list[float] = []
        self._poses: list[tuple[float, float, float]] = []

    # ----------------------------------------------------------------- input
    @property
    def audio_end_time(self) -> float | None:
        """Time (s) just after the last audio sample received; None before any audio."""
        if self._t0 is None:
            return None
        return self._t0 + (self._buf_start + len(self._buf)) / self.fs

    @property
    def waiting(self) -> int:
        """Segments cut from the audio that are waiting for their pose."""
        return len(self._pending)

    def feed_audio(self, chunk: Any, start_time: float) -> list[RangeMeasurement]:
        """Append a mono chunk (any length) whose first sample is at ``start_time`` (s).

        Returns the measurements that became ready. A malformed chunk raises MeasurementError and
        leaves the stream unchanged.
        """
        self._check_open()
        audio = np.asarray(chunk, dtype=float)
        if audio.ndim != 1:
            raise MeasurementError(f"audio chunk must be 1-D (mono), got shape {audio.shape}; "
                                   f"select a channel first")
        if not np.isfinite(audio).all():
            bad = int(np.argmax(~np.isfinite(audio)))
            raise MeasurementError(f"audio chunk has a non-finite sample at index {bad} ({audio[bad]!r}); "
                                   f"the stream is unchanged")
        start = finite_float("start_time", start_time)
        end = self.audio_end_time
        if end is not None and start < end - self.time_tolerance:
            raise MeasurementError(f"audio chunk starts at t={start:.6f} s, before the end of the previous chunk "
                                   f"(t={end:.6f} s); the stream is unchanged")
        if end is None or start > end + self.time_tolerance:
            if end is not None:
                # A gap: segments spanning it would mix unrelated audio, so restart the buffer there.
                self.stats.audio_gaps += 1
            self._t0 = start
            self._buf = np.zeros(0)
            self._buf_start = 0
            self._next_start = 0
        if len(audio) == 0:
            return []
        self._buf = np.concatenate([self._buf, audio]) if len(self._buf) else audio.copy()
        buf_end = self._buf_start + len(self._buf)
        assert self._t0 is not None
        while self._next_start + self._win_n <= buf_end:
            i0 = self._next_start - self._buf_start
            seg = self._buf[i0:i0 + self._win_n].copy()
            centre = self._t0 + (self._next_start + 0.5 * self._win_n) / self.fs
            self._pending.append(_Segment(centre, seg))
            self.stats.segments += 1
            self._next_start += self._hop_n
        keep_from = min(self._next_start, buf_end) - self._buf_start
        if keep_from > 0:
            self._buf = self._buf[keep_from:]
            self._buf_start += keep_from
        if self.max_wait is not None:
            newest = self.audio_end_time
            while self._pending and newest - self._pending[0].centre > self.max_wait + 0.5 * self.window:
                self._drop_head()
        return self._drain()

    def feed_pose(self, time: float, pose: Sequence[float]) -> list[RangeMeasurement]:
        """Add the robot pose ``(x, y, theta)`` (m, m, rad) at ``time`` (s); times must increase strictly.

        Returns the measurements that became ready. A bad pose raises MeasurementError and leaves
        the stream unchanged.
        """
        self._check_open()
        t = finite_float("pose time", time)
        try:
            p = tuple(map(float, pose))
        except (TypeError, ValueError):
            raise MeasurementError(f"pose must be (x, y, theta) numbers, got {pose!r}") from None
        if len(p) != 3:
            raise MeasurementError(f"pose must have 3 elements (x, y, theta), got {len(p)}: {pose!r}")
        if not all(map(math.isfinite, p)):
            raise MeasurementError(f"pose at t={t:.6f} s must be finite, got {p!r}")
        if self._pose_times and t <= self._pose_times[-1]:
            raise MeasurementError(f"pose time went backwards or repeated: t={t:.6f} s after "
                                   f"t={self._pose_times[-1]:.6f} s; the stream is unchanged")
        self._pose_times.append(t)
        self._poses.append(p)  # type: ignore[arg-type]
        return self._drain()

    def close(self) -> StreamReport:
        """End the stream: segments still waiting for a pose are reported, never measured."""
        if not self._closed:
            while self._pending:
                self._drop_head()
            self._closed = True
        return StreamReport(self.stats, tuple(self._unposed))

    # -------------------------------------------------------------- internals
    def _check_open(self) -> None:
        if self._closed:
            raise MeasurementError("the stream is closed; make a new one")

    def _drop_head(self) -> None:
        seg = self._pending.popleft()
        self._unposed.append(seg.centre)
        self.stats.without_pose += 1

    def _drain(self) -> list[RangeMeasurement]:
        out: list[RangeMeasurement] = []
        times = self._pose_times
        while self._pending:
            # Segments whose pose can be interpolated now, oldest first; several at once (a long chunk, or
            # poses arriving late) go to the front-end as one batch, which gives the same ranges faster.
            ready: list[tuple[_Segment, tuple[float, float, float], Any]] = []
            for seg in self._pending:
                if len(ready) == self.max_batch or not times or times[-1] < seg.centre:
                    break  # its pose has not arrived yet: wait
                if seg.centre < times[0]:
                    ready.append((seg, None, None))  # no earlier pose will ever arrive: it cannot be posed
                    continue
                pose, velocity = self._pose_at(seg.centre)
                x, y, theta = pose
                rx, ry = rotated_offset(theta, self.sensor_offset)
                vx, vy, omega = velocity  # the sensor moves at v + omega x r
                ready.append((seg, (pose, (vx - omega * ry, vy + omega * rx)),
                              SegmentContext(seg.centre, (x + rx, y + ry))))
            if not ready:
                break
            posed = [(seg, pose, ctx) for seg, pose, ctx in ready if pose is not None]
            tic = _time.perf_counter()
            if len(posed) == 1:
                results = [self.frontend.estimate(posed[0][0].audio, self.fs, posed[0][2])]
            elif posed:
                results = list(self.frontend.estimate_batch([p[0].audio for p in posed], self.fs,
                                                            [p[2] for p in posed]))
            else:
                results = []
            self.stats.frontend_seconds += _time.perf_counter() - tic
            if len(results) != len(posed):
                raise MeasurementError(f"the front-end returned {len(results)} results for {len(posed)} segments")
            # Only now, with every result in hand, do the segments leave the queue (a raising front-end
            # leaves the stream as it was).
            for _ in ready:
                self._pending.popleft()
            by_segment = {id(p[0]): r for p, r in zip(posed, results)}
            for seg, pose, _ctx in ready:
                if pose is None:
                    self._unposed.append(seg.centre)
                    self.stats.without_pose += 1
                    continue
                result = by_segment[id(seg)]
                if result is None:
                    self.stats.rejected += 1  # no usable signal: skipped, never fed as a zero range
                    continue
                if not isinstance(result, RangeEstimate):
                    raise MeasurementError(f"the front-end returned {type(result).__name__}; expected a "
                                           f"RangeEstimate or None")
                out.append(RangeMeasurement(seg.centre, pose[0], result.range, result.sigma,
                                            sensor_offset=self.sensor_offset, landmark=self.landmark,
                                            kind=result.kind, sensor_velocity=pose[1]))
                self.stats.measured += 1
        self._trim_poses()
        return out

    def _pose_at(self, t: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The pose at ``t`` (within the stamped span), linear in position and in heading on the circle,
        and its rate ``(vx, vy, omega)`` there (m/s, rad/s: that of the interval ``(t0, t1]`` holding ``t``,
        of the first interval at the first pose, zero with a single pose).

        The same interpolation as :func:`mono_ssl.geometry.interpolate_poses` on the two bracketing poses,
        written out in floats: called once per hop, numpy's per-call overhead would dominate.
        """
        times = self._pose_times
        if len(times) < 2:
            return self._poses[-1], (0.0, 0.0, 0.0)
        # the interval ending at or after t (t0 < t <= t1): at a pose's own time the rate is that of the
        # interval before it, known as soon as the pose is, whatever arrives later
        i = min(max(bisect.bisect_left(times, t), 1), len(times) - 1)
        t0, t1 = times[i - 1], times[i]
        (x0, y0, th0), (x1, y1, th1) = self._poses[i - 1], self._poses[i]
        span = t1 - t0
        f = (t - t0) / span
        dth = (th1 - th0 + math.pi) % (2.0 * math.pi) - math.pi
        theta = (th0 + f * dth + math.pi) % (2.0 * math.pi) - math.pi
        return ((x0 + f * (x1 - x0), y0 + f * (y1 - y0), theta),
                ((x1 - x0) / span, (y1 - y0) / span, dth / span))

    def _trim_poses(self) -> None:
        # Keep the pose just before the next centre time still to come; older ones are never needed.
        if len(self._pose_times) < POSE_TRIM_LENGTH:
            return
        if self._pending:
            next_centre = self._pending[0].centre
        elif self._t0 is not None:
            next_centre = self._t0 + (self._next_start + 0.5 * self._win_n) / self.fs
        else:
            return
        i = bisect.bisect_right(self._pose_times, next_centre) - 1
        if i > 0:
            del self._pose_times[:i]
            del self._poses[:i]


def _piece_bounds(pieces: Sequence[tuple[int, float]], n_samples: int, fs: int) -> list[tuple[int, int, float]]:
    """``(first sample, end sample, start time)`` of each piece of a recording with gaps (see :func:`replay`)."""
    try:
        firsts = [int(first) for first, _ in pieces]
        starts = [finite_float("piece start time", start) for _, start in pieces]
    except (TypeError, ValueError):
        raise MeasurementError(f"pieces must be (first sample index, start time s) pairs, got {pieces!r}") from None
    if not firsts or firsts[0] != 0 or any(b <= a for a, b in zip(firsts, firsts[1:])) \
            or firsts[-1] >= max(n_samples, 1):
        raise MeasurementError(f"pieces must start at sample 0, then at increasing indices below the {n_samples} "
                               f"samples; got first samples {firsts}")
    for k in range(1, len(firsts)):
        previous_end = starts[k - 1] + (firsts[k] - firsts[k - 1]) / fs
        if starts[k] < previous_end:
            raise MeasurementError(f"piece {k} starts at t={starts[k]:.6f} s, before the previous piece ends "
                                   f"(t={previous_end:.6f} s)")
    return list(zip(firsts, firsts[1:] + [n_samples], starts))


def replay(stream: RangeStream | OnlineLocalizer | MultiStream, audio: np.ndarray, pose_times: np.ndarray,
           poses: np.ndarray, start_time: float = 0.0, chunk_seconds: float | None = None,
           pieces: Sequence[tuple[int, float]] | None = None) -> Iterator[Any]:
    """Feed a whole recording to ``stream`` as a live system would, yielding what it returns, item by item
    (:func:`replay_calls` yields each feed call's list instead; same arguments).

    The audio (mono, at the stream's rate, first sample at ``start_time`` s) goes in chunks of
    ``chunk_seconds`` (default: the hop); before each chunk, every pose stamped up to that chunk's end
    is fed. Remaining poses are fed at the end; the stream is not closed.

    ``pieces`` describes a recording with gaps: ``audio`` then holds only the recorded samples, and
    ``pieces`` the ``(first sample index, start time s)`` of each contiguous piece, the first at index 0,
    each starting no earlier than the previous one ends (``start_time`` is then unused). Sample ``n`` of
    the piece starting at index ``i`` and time ``t`` is at ``t + (n - i) / fs``. A piece's chunks never
    straddle its end, so a stream whose ``time_tolerance`` is 0 restarts its buffer at every gap.
    """
    for returned in replay_calls(stream, audio, pose_times, poses, start_time, chunk_seconds, pieces):
        yield from returned


def replay_calls(stream: RangeStream | OnlineLocalizer | MultiStream, audio: np.ndarray, pose_times: np.ndarray,
                 poses: np.ndarray, start_time: float = 0.0, chunk_seconds: float | None = None,
                 pieces: Sequence[tuple[int, float]] | None = None) -> Iterator[list[Any]]:
    """:func:`replay`, yielding the list each ``feed_audio`` or ``feed_pose`` call returns (empty ones
    skipped): what a live system gets at once, e.g. every front-end's measurement of one segment."""
    audio = np.asarray(audio, dtype=float)
    pose_times = np.asarray(pose_times, dtype=float)
    poses = np.asarray(poses, dtype=float)
    if pose_times.ndim != 1 or poses.shape != (len(pose_times), 3):
        raise MeasurementError(f"poses must have shape ({len(pose_times)}, 3) to match pose_times, got {poses.shape}")
    fs = stream.fs
    n = max(1, int(round((chunk_seconds if chunk_seconds is not None else stream.hop) * fs)))
    bounds = [(0, len(audio), start_time)] if pieces is None else _piece_bounds(pieces, len(audio), fs)
    k = 0
    for first, end, piece_start in bounds:
        for i0 in range(first, end, n):
            chunk = audio[i0:min(i0 + n, end)]
            chunk_end = piece_start + (i0 - first + len(chunk)) / fs
            while k < len(pose_times) and pose_times[k] <= chunk_end:
                if returned := stream.feed_pose(pose_times[k], poses[k]):
                    yield returned
                k += 1
            if returned := stream.feed_audio(chunk, piece_start + (i0 - first) / fs):
                yield returned
    while k < len(pose_times):
        if returned := stream.feed_pose(pose_times[k], poses[k]):
            yield returned
        k += 1


class OnlineLocalizer:
    """Online sound-source localisation: a front-end and one backend behind a :class:`RangeStream`.

    ``feed_audio(chunk, start_time)`` and ``feed_pose(time, pose)`` return the new
    :class:`~mono_ssl.types.Estimate` objects (one per measurement the backend fused);
    :meth:`run` replays a whole recording; :meth:`close` reports segments that never got a pose.
    ``measurements`` and ``estimates`` keep every measurement fused and its estimate when ``keep_history``
    is true; ``backend_seconds`` is the wall time spent in ``backend.update``. A measurement the backend
    raises a mono-ssl error on is skipped and counted in ``backend_failures`` (``last_backend_error``).
    """

    def __init__(self, frontend: Any, backend: Any, window: float = 0.2, hop: float = 0.1,
                 sensor_offset: Sequence[float] = (0.0, 0.0), landmark: LandmarkId = 0, fs: int = 16000,
                 time_tolerance: float = 0.02, max_wait: float | None = None, max_batch: int = 64,
                 keep_history: bool = True) -> None:
        if not hasattr(backend, "update"):
            raise MeasurementError(f"backend must have an update(measurement) method, got {type(backend).__name__}")
        self.stream = RangeStream(frontend, fs=fs, window=window, hop=hop, sensor_offset=sensor_offset,
                                  landmark=landmark, time_tolerance=time_tolerance, max_wait=max_wait,
                                  max_batch=max_batch)
        self.backend = backend
        self.keep_history = keep_history
        self.measurements: list[RangeMeasurement] = []
        self.estimates: list[Estimate] = []
        self.trace = BackendTrace(type(backend).__name__)

    #: The stream's sampling rate (Hz), hop and window (s) and counters.
    fs = property(lambda self: self.stream.fs)
    hop = property(lambda self: self.stream.hop)
    window = property(lambda self: self.stream.window)
    stats = property(lambda self: self.stream.stats)

    def feed_audio(self, chunk: Any, start_time: float) -> list[Estimate]:
        """Append a mono audio chunk starting at ``start_time`` (s); return the new estimates."""
        return self._fuse(self.stream.feed_audio(chunk, start_time))

    def feed_pose(self, time: float, pose: Sequence[float]) -> list[Estimate]:
        """Add the robot pose ``(x, y, theta)`` at ``time`` (s); return the new estimates."""
        return self._fuse(self.stream.feed_pose(time, pose))

    def run(self, audio: np.ndarray, pose_times: np.ndarray, poses: np.ndarray, start_time: float = 0.0,
            chunk_seconds: float | None = None) -> list[Estimate]:
        """Replay a whole recording (see :func:`replay`) and close the stream; every estimate in order."""
        out = list(replay(self, audio, pose_times, poses, start_time=start_time, chunk_seconds=chunk_seconds))
        self.close()
        return out

    def close(self) -> StreamReport:
        """End the stream; the report lists segments that never got a pose."""
        return self.stream.close()

    @property
    def backend_seconds(self) -> float:
        """Wall time spent in ``backend.update`` (s), failed updates included."""
        return sum(self.trace.update_seconds) + self.trace.failed_seconds

    @property
    def backend_failures(self) -> int:
        return self.trace.failures

    @property
    def last_backend_error(self) -> str | None:
        return self.trace.last_error

    def _fuse(self, measurements: list[RangeMeasurement]) -> list[Estimate]:
        out = []
        for m in measurements:
            est = self.trace.record(self.backend, m, keep=False)
            if est is None:
                continue  # refused: counted in the trace; the stream goes on
            out.append(est)
            if self.keep_history:
                self.measurements.append(m)
                self.estimates.append(est)
        return out


@dataclass
class BackendTrace:
    """One backend's run: estimate ``times`` (s), ``positions`` (N, 2) m, ``covariances`` (N, 2, 2) m²,
    wall time of each ``update`` (s), whether each estimate came from measurements (``initialised``;
    False while a backend still reports its prior), the failures (measurements it raised on, skipped), the
    front-ends whose measurements it took (``frontends``) and the last estimate's ``final_info``."""

    name: str
    times: list[float] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)
    covariances: list[np.ndarray] = field(default_factory=list)
    update_seconds: list[float] = field(default_factory=list)
    initialised: list[bool] = field(default_factory=list)
    failures: int = 0
    failed_seconds: float = 0.0
    last_error: str | None = None
    final_info: dict[str, Any] = field(default_factory=dict)
    frontends: tuple[str, ...] = ()
    _last: Estimate | None = field(default=None, repr=False, compare=False)  # the last estimate recorded

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(times (N,), positions (N, 2), covariances (N, 2, 2))`` as numpy arrays."""
        n = len(self.times)
        return (np.asarray(self.times, dtype=float), np.asarray(self.positions, dtype=float).reshape(n, 2),
                np.asarray(self.covariances, dtype=float).reshape(n, 2, 2))

    def record(self, backend: Any, measurement: RangeMeasurement, keep: bool = True) -> Estimate | None:
        """Feed ``measurement`` to ``backend`` and record the outcome: its update's wall time, and the
        estimate (kept in the history when ``keep``), or, when the backend raises a mono-ssl error (it then
        keeps its state, by the Backend contract), the failure; returns the estimate or None."""
        return self.record_many(backend, [measurement], keep)

    def record_many(self, backend: Any, measurements: Sequence[RangeMeasurement], keep: bool = True) -> Estimate | None:
        """:meth:`record` for measurements that arrive together: one ``backend.update_many``, one estimate and
        one update time. If the backend refuses the group (it then keeps its state), or has no such method,
        each goes in with its own update, recorded as :meth:`record` records it, so that one refused
        measurement does not take the others with it; returns the last estimate or None."""
        if len(measurements) > 1 and hasattr(backend, "update_many"):
            tic = _time.perf_counter()
            try:
                est = backend.update_many(measurements)
            except MonoSSLError:
                self.failed_seconds += _time.perf_counter() - tic
            else:
                return self._recorded(est, _time.perf_counter() - tic, keep)
        est = None
        for m in measurements:
            est = self._record_one(backend, m, keep) or est
        return est

    def _record_one(self, backend: Any, measurement: RangeMeasurement, keep: bool) -> Estimate | None:
        tic = _time.perf_counter()
        try:
            est = backend.update(measurement)
        except MonoSSLError as exc:
            self.failures += 1
            self.last_error = str(exc)
            self.failed_seconds += _time.perf_counter() - tic
            return None
        return self._recorded(est, _time.perf_counter() - tic, keep)

    def _recorded(self, est: Estimate, seconds: float, keep: bool) -> Estimate:
        self.update_seconds.append(seconds)
        if est is self._last and keep and self.times:  # a smoother between solves returns its last estimate
            self.times.append(self.times[-1])
            self.positions.append(self.positions[-1])
            self.covariances.append(self.covariances[-1])
            self.initialised.append(self.initialised[-1])
            return est
        self._last = est
        self.final_info = dict(est.info)
        if keep:
            self.times.append(est.time)
            self.positions.append(np.array(est.position))
            self.covariances.append(np.array(est.covariance))
            self.initialised.append(bool(est.info.get("initialised", True)))
        return est

    def first_initialised(self) -> int | None:
        """Index of the first estimate made from measurements rather than the prior; None if there is none
        (a trace without the ``initialised`` flags counts every estimate)."""
        if len(self.initialised) != len(self.times):
            return 0 if self.times else None
        return next((i for i, ok in enumerate(self.initialised) if ok), None)


@dataclass
class RecordingResult:
    """What :func:`localize_recording` returns: one trace per backend, the measurements (of every
    front-end, in time order), the stream report of each front-end (``reports``; ``report`` is the first's)
    and ``sources``, the front-end label of each measurement; ``hops``, the segments of the run's hop grid
    (a front-end that ran on every ``k``-th segment only had ``1 / k`` of them)."""

    traces: dict[str, BackendTrace]
    measurements: list[RangeMeasurement]
    report: StreamReport
    audio_seconds: float
    reports: dict[str, StreamReport] = field(default_factory=dict)
    sources: list[str] = field(default_factory=list)
    hops: int = 0


#: The front-end label :func:`localize_recording` gives a single front-end passed on its own.
DEFAULT_FRONTEND = "frontend"


class MultiStream:
    """Several front-ends over one audio stream: one :class:`RangeStream` each (same ``window``, ``hop``
    and clock), fed the same chunks and poses. ``feed_audio`` and ``feed_pose`` return ``(label,
    measurement)`` pairs of every front-end, in time order (front-ends in their given order at equal
    times), so that a backend fed several of them sees non-decreasing times. ``every`` maps a label to its
    stream's ``every`` (1 where not given): that front-end runs on every ``k``-th segment only, whose centre
    times are those of the other front-ends' segments there."""

    def __init__(self, frontends: Mapping[str, Any], every: Mapping[str, int] | None = None, **stream: Any) -> None:
        if not frontends:
            raise MeasurementError("MultiStream needs at least one front-end")
        every = dict(every or {})
        unknown = [label for label in every if label not in frontends]
        if unknown:
            raise MeasurementError(f"every: {', '.join(map(repr, unknown))} is not one of the front-ends "
                                   f"{', '.join(map(repr, frontends))}")
        self.every = {str(label): check_every(every.get(label, 1), f"every of front-end {label!r}")
                      for label in frontends}
        self.streams = {str(label): RangeStream(frontend, every=self.every[str(label)], **stream)
                        for label, frontend in frontends.items()}
        first = next(iter(self.streams.values()))
        self.fs, self.hop, self.window = first.fs, first.hop, first.window

    def feed_audio(self, chunk: Any, start_time: float) -> list[tuple[str, RangeMeasurement]]:
        return self._merge({label: s.feed_audio(chunk, start_time) for label, s in self.streams.items()})

    def feed_pose(self, time: float, pose: Sequence[float]) -> list[tuple[str, RangeMeasurement]]:
        return self._merge({label: s.feed_pose(time, pose) for label, s in self.streams.items()})

    def close(self) -> dict[str, StreamReport]:
        return {label: s.close() for label, s in self.streams.items()}

    @staticmethod
    def _merge(batches: Mapping[str, list[RangeMeasurement]]) -> list[tuple[str, RangeMeasurement]]:
        pairs = [(label, m) for label, ms in batches.items() for m in ms]
        if len(batches) > 1:
            pairs.sort(key=lambda pair: pair[1].time)  # stable: front-end order at equal times
        return pairs


def _same_time(pairs: list[tuple[str, RangeMeasurement]]) -> Iterator[list[tuple[str, RangeMeasurement]]]:
    """The ``(label, measurement)`` pairs of one feed call (in time order) as runs of equal time: one
    segment's measurements from every front-end."""
    start = 0
    for i in range(1, len(pairs) + 1):
        if i == len(pairs) or pairs[i][1].time != pairs[start][1].time:
            yield pairs[start:i]
            start = i


def _sigma_scale(backend: str, route: Mapping[str, Any], label: str) -> float:
    factor = route[label]
    if isinstance(factor, bool) or not isinstance(factor, (int, float)) or not (math.isfinite(factor) and factor > 0):
        raise MeasurementError(f"route of backend {backend!r}: the sigma factor of front-end {label!r} must be a "
                               f"finite number > 0, got {factor!r}")
    return float(factor)


def localize_recording(frontend: Any, backends: Mapping[str, Any], audio: np.ndarray, fs: int,
                       pose_times: np.ndarray, poses: np.ndarray, window: float = 0.2, hop: float = 0.1,
                       sensor_offset: Sequence[float] = (0.0, 0.0), landmark: LandmarkId = 0,
                       start_time: float = 0.0, chunk_seconds: float | None = None,
                       routes: Mapping[str, Sequence[str] | Mapping[str, float]] | None = None,
                       pieces: Sequence[tuple[int, float]] | None = None,
                       every: Mapping[str, int] | None = None) -> RecordingResult:
    """Run the front-end(s) once over a recording, online, and feed every backend its measurements.

    ``frontend`` is one front-end or a mapping label -> front-end (several run side by side on the same
    segments); ``routes`` maps a backend label to the front-end labels whose measurements it takes (a
    backend not named takes every front-end's), as a sequence, or as a mapping label -> sigma factor: that
    backend then receives those measurements with their sigma multiplied by the factor. A factor
    ``sqrt(tau / hop)`` states errors correlated over ``tau`` seconds (a learned range's room-dependent
    bias) as the independent ones a backend assumes: ``n`` measurements then carry the information of the
    ``n hop / tau`` independent ones they are worth. ``every`` maps a front-end label to ``k``: it runs on
    every ``k``-th segment only (:class:`MultiStream`), whose times its measurements then share with the
    other front-ends'. The backends see their measurement sequences side by side, as each would online; a
    backend that takes several front-ends gets each segment's measurements together
    (:meth:`BackendTrace.record_many`: one solve, one estimate per segment). A backend that raises a mono-ssl
    error on a measurement keeps its state, the failure is counted in its trace and the run goes on.
    ``pieces`` places a recording with gaps (see :func:`replay`); the streams then take every piece boundary
    with a positive gap as a gap (time tolerance 0, as the pieces' times are exact), so no segment spans
    missing audio.
    """
    frontends = dict(frontend) if isinstance(frontend, Mapping) else {DEFAULT_FRONTEND: frontend}
    routes = dict(routes or {})
    for name, wanted in routes.items():
        unknown = [w for w in wanted if w not in frontends]
        if name not in backends or unknown or not wanted:
            raise MeasurementError(f"route of backend {name!r}: {list(wanted)!r} must name one or more of the "
                                   f"front-ends {', '.join(map(repr, frontends))}, for a backend in the run")
    takes = {name: tuple(routes.get(name, tuple(frontends))) for name in backends}
    scales = {name: {label: _sigma_scale(name, route, label) for label in route}
              for name, route in routes.items() if isinstance(route, Mapping)}
    exact = {} if pieces is None else {"time_tolerance": 0.0}
    stream = MultiStream(frontends, every=every, fs=fs, window=window, hop=hop, sensor_offset=sensor_offset,
                         landmark=landmark, **exact)
    traces = {name: BackendTrace(name, frontends=takes[name]) for name in backends}
    listeners = {label: [name for name in backends if label in takes[name]] for label in frontends}
    measurements: list[RangeMeasurement] = []
    sources: list[str] = []
    for returned in replay_calls(stream, audio, pose_times, poses, start_time=start_time,
                                 chunk_seconds=chunk_seconds, pieces=pieces):
        for group in _same_time(returned):
            taken: dict[str, list[RangeMeasurement]] = {}
            for label, m in group:
                measurements.append(m)
                sources.append(label)
                for name in listeners[label]:
                    factor = scales.get(name, {}).get(label, 1.0)
                    taken.setdefault(name, []).append(m if factor == 1.0 else replace(m, sigma=m.sigma * factor))
            for name, ms in taken.items():
                traces[name].record_many(backends[name], ms)
    reports = stream.close()
    hops = max(r.stats.segments * stream.every[label] for label, r in reports.items())
    return RecordingResult(traces, measurements, next(iter(reports.values())), len(audio) / fs, reports, sources,
                           hops)
