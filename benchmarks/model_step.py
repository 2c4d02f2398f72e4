"""Training-step throughput of the front-end networks: samples/s for forward + backward + Adam step.

Prints one row per variant (literal ops, fast ops, optionally torch.compile, SeldNet) for batches
of 0.2 s segments at 16 kHz. Usage::

    python benchmarks/model_step.py [--batch 84] [--threads 2] [--steps 10] [--compile] [--seldnet]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

# Idle OpenMP threads spin by default. On a shared 2-core machine a spinning thread steals the core
# its partner needs: measured here, 2 threads gave 17.5 samples/s with spinning and 135 with passive
# waiting. Must be set before torch loads OpenMP; an explicit OMP_WAIT_POLICY in the environment wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch

from frontends.filter_attention import FilterAttentionNet
from frontends.seldnet import SeldNet


def step_rate(model: torch.nn.Module, batch: int, samples: int, steps: int, warmup: int) -> tuple[float, float]:
    """(samples per wall second, samples per process CPU second) of MSE forward + backward + clipped Adam
    step, over ``steps`` steps after ``warmup``. On a shared machine the CPU-time figure is the steadier."""
    gen = torch.Generator().manual_seed(0)
    audio = torch.randn(batch, samples, generator=gen)
    target = torch.rand(batch, generator=gen) * 5
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.train()

    def one() -> None:
        opt.zero_grad(set_to_none=True)
        loss = torch.nn.functional.mse_loss(model(audio), target)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()

    for _ in range(warmup):
        one()
    start, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        one()
    return batch * steps / (time.perf_counter() - start), batch * steps / (time.process_time() - cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=84)
    parser.add_argument("--seconds", type=float, default=0.2, help="segment length (s)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--compile", action="store_true", help="also time torch.compile of the fast model")
    parser.add_argument("--seldnet", action="store_true", help="also time SeldNet")
    parser.add_argument("--no-literal", action="store_true", help="skip the slow literal reference")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    samples = int(round(args.seconds * 16000))
    rows = []
    if not args.no_literal:
        torch.manual_seed(0)
        literal = FilterAttentionNet()
        literal.literal = True
        rows.append(("FilterAttentionNet literal ops", step_rate(literal, args.batch, samples, args.steps,
                                                                 args.warmup)))
    torch.manual_seed(0)
    rows.append(("FilterAttentionNet fast ops", step_rate(FilterAttentionNet(), args.batch, samples, args.steps,
                                                          args.warmup)))
    if args.compile:
        torch.manual_seed(0)
        compiled = torch.compile(FilterAttentionNet())
        rows.append(("FilterAttentionNet fast + torch.compile",
                     step_rate(compiled, args.batch, samples, args.steps, args.warmup + 2)))
    if args.seldnet:
        torch.manual_seed(0)
        rows.append(("SeldNet", step_rate(SeldNet(), args.batch, samples, args.steps, args.warmup)))
    print(f"# training step, batch {args.batch} x {args.seconds} s, {args.threads} torch threads, "
          f"torch {torch.__version__}, {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs")
    print(f"{'variant':<42} {'samples/s':>10} {'s/batch':>8} {'samples/CPU-s':>14}")
    for name, (rate, cpu_rate) in rows:
        print(f"{name:<42} {rate:>10.1f} {args.batch / rate:>8.3f} {cpu_rate:>14.1f}")
    print(f"# load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs: other processes slow the wall-clock "
          f"figures; samples/CPU-s x threads bounds the unloaded rate")


if __name__ == "__main__":
    main()
