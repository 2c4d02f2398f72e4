"""How much the neural ranges can add to the pseudo-ranges: the Cramér-Rao bound on the source position
over time, toa alone against toa + neural, on the demo scenario (the paper's room and circle, Locations
A-D, a drifting loudspeaker clock), with each front-end's noise as measured on the same recording.

Per location the recording is simulated (``faithful`` or ``calibrated`` RIR mode) and both front-ends of
``configs/demo.yaml`` run over it. Against the truth:

- the pseudo-ranges' residual ``ρ - d - b - β t`` (``b``, ``β`` fitted, ``d`` the true 3-D distance):
  its standard deviation ``σ_toa`` (slow components included);
- the neural ranges' error ``e = r - d₂`` (``d₂`` the 2-D distance the network is trained on): its
  standard deviation ``σ_n`` and its correlation time ``τ = hop · (1 + 2 Σ_k ρ_k)`` (``ρ_k`` its
  autocorrelation at lag ``k``, summed to the first negative lag), so that ``n`` neural ranges carry the
  information of ``n hop / τ`` independent ones: each enters with ``σ_n sqrt(τ / hop)``.

The Fisher information of ``θ = (x, y, b, β, Δh, k)`` is accumulated measurement by measurement from the
Jacobians at the truth (a pseudo-range: ``(u / d, 1, t, Δh / d, 0)``; a neural range read as ``k d₂``:
``(u₂ / d₂, 0, 0, 0, d₂)`` at ``k = 1``), with the backends' default priors (``β``: 200 ppm of the speed of
sound; ``b``, ``Δh`` nearly flat). The neural ranges' scale ``k`` is either known (``fused``: a front-end
calibrated absolutely in this room) or estimated with the fused backends' prior ``N(1, 0.2²)``
(``calibration: scale``, ``scale_prior_sigma``; ``fused, k``): a model that reads unheard rooms at
0.7–1.2 × their distance needs it. The table gives ``sqrt(tr C_xy)`` of ``C = I⁻¹`` at the listed times and
the first time it falls to 0.05 m (a 2σ of about 0.1 m, the acceptance radius), for each. Usage::

    python benchmarks/toa_information.py [--mode faithful calibrated] [--locations A B C D] [--snr 10]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

LOCATIONS = {"A": (2.0, 2.5), "B": (2.5, 2.5), "C": (1.5, 2.5), "D": (2.0, 2.0)}
SKEWS = {"A": 40.0, "B": -60.0, "C": 60.0, "D": -25.0}  # as benchmarks/toa.py
TIMES = (20.0, 30.0, 40.0, 50.0, 60.0, 80.0)
TARGET = 0.05  # m: sqrt(tr C_xy) at which the 2-sigma circle is about the 0.1 m acceptance radius
SPEED_OF_SOUND = 343.0
DRIFT_PRIOR_PPM = 200.0
SCALE_PRIOR_SIGMA = 0.2  # the smoothers' scale_prior_sigma (calibration: scale)


def correlation_time(e: np.ndarray, hop: float) -> float:
    """``hop (1 + 2 Σ ρ_k)`` over the lags before the autocorrelation first turns negative (s)."""
    e = e - e.mean()
    n = len(e)
    spectrum = np.fft.rfft(e, 2 * n)
    acf = np.fft.irfft(spectrum * np.conj(spectrum))[:n]
    acf /= acf[0]
    negative = np.nonzero(acf < 0.0)[0]
    stop = int(negative[0]) if len(negative) else n
    return hop * (1.0 + 2.0 * float(acf[1:stop].sum()))


def bound_track(toa: np.ndarray, neural: np.ndarray | None, source: np.ndarray, dh: float, sigma_toa: float,
                sigma_neural: float, scale_prior_sigma: float | None = None) -> dict[float, float]:
    """``sqrt(tr C_xy)`` (m) at each of :data:`TIMES` and at ``"target"`` the first time it is <= TARGET.

    ``toa`` and ``neural`` are rows ``(t, x, y)`` of the sensor positions of each front-end's measurements;
    ``scale_prior_sigma``: the neural ranges' scale ``k`` is estimated with prior ``N(1, σ²)`` (None: known)."""
    rows = [(t, x, y, True) for t, x, y in toa]
    if neural is not None:
        rows += [(t, x, y, False) for t, x, y in neural]
    rows.sort(key=lambda r: (r[0], r[3]))
    scale_info = 1e12 if scale_prior_sigma is None else 1.0 / scale_prior_sigma ** 2
    info = np.diag([0.0, 0.0, 1e-6, 1.0 / (DRIFT_PRIOR_PPM * 1e-6 * SPEED_OF_SOUND) ** 2, 1e-4, scale_info])
    out: dict[float | str, float] = {}
    marks = list(TIMES)
    target = None
    for t, x, y, is_toa in rows:
        u = source - np.array([x, y])
        if is_toa:
            d = float(np.sqrt(u @ u + dh * dh))
            j = np.array([u[0] / d, u[1] / d, 1.0, t, dh / d, 0.0])
            info += np.outer(j, j) / sigma_toa ** 2
        else:
            d2 = float(np.hypot(*u))
            j = np.array([u[0] / d2, u[1] / d2, 0.0, 0.0, 0.0, d2])
            info += np.outer(j, j) / sigma_neural ** 2
        due = (marks and t >= marks[0]) or (target is None and is_toa and int(round(t * 10)) % 5 == 0)
        if not due:
            continue
        try:
            cov = np.linalg.inv(info)
        except np.linalg.LinAlgError:
            continue
        sd = float(np.sqrt(max(cov[0, 0] + cov[1, 1], 0.0)))
        while marks and t >= marks[0]:
            out[marks.pop(0)] = sd
        if target is None and sd <= TARGET:
            target = t
    out["target"] = target if target is not None else float("nan")
    return out


def run_one(job: tuple[str, str, float]) -> dict:
    mode, location, snr = job
    import torch

    from mono_ssl import scene as scenes
    from mono_ssl.config import load_config
    from mono_ssl.paths import find_config
    from mono_ssl.pipeline import localize_recording
    from mono_ssl.trajectories import circle

    torch.set_num_threads(1)
    plan = scenes.parse_demo(load_config(find_config("demo")), "configs/demo.yaml")
    source = {"position": LOCATIONS[location], "height": plan["source"]["height"]}
    audio = dict(plan["audio"], snr_db=snr, source_clock_ppm=SKEWS[location])
    room = dict(plan["room"], calibrate_t60=mode == "calibrated")
    trajectory = circle(1.0, 0.04, 10.0, 1.0, (0.0, 0.0, 0.0))
    recording = scenes.simulate(room, plan["frame_origin"], source, plan["microphone"], audio, trajectory,
                                1000 + ord(location))
    result = localize_recording(scenes.build_frontends(plan["frontends"]), {}, recording.audio, recording.fs,
                                recording.trajectory.times, recording.trajectory.poses,
                                sensor_offset=plan["microphone"]["offset"],
                                start_time=float(recording.trajectory.times[0]))
    t0 = float(recording.trajectory.times[0])
    s = np.array(LOCATIONS[location])
    dh = abs(source["height"] - plan["microphone"]["height"])
    by = {"toa": [], "neural": []}
    for m, label in zip(result.measurements, result.sources):
        by[label].append((m.time - t0, *m.sensor_xy, m.range))
    toa, neural = np.array(by["toa"]), np.array(by["neural"])
    d3 = np.sqrt((toa[:, 1] - s[0]) ** 2 + (toa[:, 2] - s[1]) ** 2 + dh * dh)
    basis = np.c_[np.ones(len(toa)), toa[:, 0]]
    residual = toa[:, 3] - d3 - basis @ np.linalg.lstsq(basis, toa[:, 3] - d3, rcond=None)[0]
    sigma_toa = float(residual.std())
    error = neural[:, 3] - np.hypot(neural[:, 1] - s[0], neural[:, 2] - s[1])
    hop = float(np.median(np.diff(neural[:, 0])))
    tau = correlation_time(error, hop)
    sigma_n = float(error.std())
    effective = sigma_n * np.sqrt(max(tau, hop) / hop)
    return {"mode": mode, "location": location, "sigma_toa_mm": 1e3 * sigma_toa,
            "neural_mae": float(np.abs(error).mean()), "neural_sd": sigma_n, "tau_s": tau,
            "neural_effective": effective,
            "toa": bound_track(toa[:, :3], None, s, dh, sigma_toa, effective),
            "fused": bound_track(toa[:, :3], neural[:, :3], s, dh, sigma_toa, effective),
            "fused_k": bound_track(toa[:, :3], neural[:, :3], s, dh, sigma_toa, effective, SCALE_PRIOR_SIGMA)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mode", nargs="+", default=["faithful", "calibrated"], choices=["faithful", "calibrated"])
    parser.add_argument("--locations", nargs="+", default=list(LOCATIONS), choices=list(LOCATIONS))
    parser.add_argument("--snr", type=float, default=10.0)
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    args = parser.parse_args()
    jobs = [(mode, loc, args.snr) for mode in args.mode for loc in args.locations]
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores; SNR {args.snr:g} dB; "
          f"position bound sqrt(tr C_xy), m; target {TARGET} m")
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(run_one, jobs))
    kinds = ("toa", "fused", "fused_k")
    times = " | ".join(f"{t:g} s toa / fused / fused, k" for t in TIMES)
    print(f"\n| mode | loc | σ_toa mm | neural MAE m | τ s | neural σ_eff m | {times} "
          f"| ≤ {TARGET} m at (toa / fused / fused, k) |")
    print("|" + "---|" * (7 + len(TIMES)))
    for r in rows:
        cells = " | ".join(" / ".join(f"{r[k][t]:.3f}" for k in kinds) for t in TIMES)
        reached = " / ".join(f"{r[k]['target']:.1f}" for k in kinds)
        print(f"| {r['mode']} | {r['location']} | {r['sigma_toa_mm']:.2f} | {r['neural_mae']:.2f} | {r['tau_s']:.1f} | "
              f"{r['neural_effective']:.2f} | {cells} | {reached} s |")
    for mode in args.mode:
        sel = [r for r in rows if r["mode"] == mode]
        medians = ", ".join(f"{k} {np.median([r[k]['target'] for r in sel]):.1f} s" for k in kinds)
        print(f"\n{mode}: median time to a {TARGET} m bound: {medians} (the bound is what an efficient estimator "
              f"could reach; the backends' times are in benchmarks/toa.py)")


if __name__ == "__main__":
    main()
