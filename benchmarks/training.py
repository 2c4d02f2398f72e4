"""Training throughput, end to end (data + step), in samples per second.

Three figures side by side on the same machine and run:
  data   the DataLoader alone (simulated segments generated on the fly by the workers),
  step   forward + backward + Adam step on one fixed batch (no data loading),
  train  the real loop of mono_ssl.training: workers generating while the model steps, every
         segment new to the workers (the first pass over a split);
  warm   the same, on segments whose room responses the workers have cached (``data_cache_mb``): what a
         long run on a small split such as Sim1 (36,000 training samples, each drawn about 13 times in
         an hour) runs at once its first pass is done.

    python benchmarks/training.py --dataset sim3 --batches 12 --workers 1 --threads 2
"""

from __future__ import annotations

import argparse
import os
import time


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", default="sim3")
    parser.add_argument("--model", default="filter_attention", choices=("filter_attention", "seldnet"))
    parser.add_argument("--calibrate-t60", default="mix", choices=("false", "true", "mix"))
    parser.add_argument("--batch", type=int, default=84)
    parser.add_argument("--batches", type=int, default=12, help="timed batches per measurement")
    parser.add_argument("--warmup", type=int, default=2, help="untimed batches first")
    parser.add_argument("--workers", type=int, nargs="+", default=[1], help="DataLoader workers to try")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch threads to try")
    parser.add_argument("--segment-seconds", type=float, default=0.2)
    parser.add_argument("--cache-mb", type=float, default=512, help="data_cache_mb of the data set")
    args = parser.parse_args(argv)

    import torch

    from mono_ssl.training import (
        EpochIndexed,
        EpochSubsetSampler,
        build_network,
        machine_description,
        make_dataset,
        make_loader,
    )

    mode = {"false": False, "true": True, "mix": "mix"}[args.calibrate_t60]
    def fresh():
        # A new data set per measurement: no cache carried over (workers fork the main process's).
        return make_dataset(args.dataset, "train", args.segment_seconds, None, mode, cache_mb=args.cache_mb)

    n_split = len(fresh())
    n = args.batch * (args.batches + args.warmup)

    def loader(workers: int, epoch: int):
        sampler = EpochSubsetSampler(n_split, n, seed=epoch)
        sampler.set_epoch(epoch)
        return make_loader(EpochIndexed(fresh()), args.batch, sampler=sampler, num_workers=workers, drop_last=True)

    def warm_loader(workers: int, epoch: int):
        # Two passes over one draw in one loader (same workers, so the same caches): the first pass
        # renders and caches every response, the timed second pass only crops.
        draw = EpochSubsetSampler(n_split, n, seed=epoch).indices().tolist()
        pairs = [(epoch, i) for i in draw] + [(epoch + 1, i) for i in draw]
        return make_loader(EpochIndexed(fresh()), args.batch, sampler=pairs, num_workers=workers, drop_last=True)

    def timed(batches, work, skip: int = 0) -> float:
        it = iter(batches)
        for _ in range(skip):
            next(it)
        for _ in range(args.warmup):
            work(*next(it))
        t0 = time.perf_counter()
        count = 0
        for _ in range(args.batches):
            audio, dist = next(it)
            work(audio, dist)
            count += audio.shape[0]
        return count / (time.perf_counter() - t0)

    print(f"machine: {machine_description()}; load average {os.getloadavg()[0]:.2f} at start")
    print(f"model {args.model}, data set {args.dataset} (calibrate_t60={args.calibrate_t60}), batch {args.batch}, "
          f"{args.segment_seconds} s segments, {args.batches} timed batches after {args.warmup} warm-up")
    print(f"{'measure':<8} {'threads':>7} {'workers':>7} {'samples/s':>10}")
    for workers in args.workers:
        rate = timed(loader(workers, 1), lambda a, d: None)
        print(f"{'data':<8} {'-':>7} {workers:>7} {rate:>10.1f}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        torch.manual_seed(0)
        model = build_network(args.model, {})
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)

        def step(audio, dist, model=model, opt=opt):
            opt.zero_grad(set_to_none=True)
            loss = torch.nn.functional.mse_loss(model(audio).reshape(-1), dist.reshape(-1))
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
            opt.step()

        fixed = next(iter(loader(0, 2)))
        rate = timed(iter(lambda fixed=fixed: fixed, None), step)
        print(f"{'step':<8} {threads:>7} {'-':>7} {rate:>10.1f}")
        for workers in args.workers:
            rate = timed(loader(workers, 3), step)
            print(f"{'train':<8} {threads:>7} {workers:>7} {rate:>10.1f}")
        for workers in args.workers:
            rate = timed(warm_loader(workers, 5), step, skip=args.batches + args.warmup)
            print(f"{'warm':<8} {threads:>7} {workers:>7} {rate:>10.1f}")
    print(f"load average {os.getloadavg()[0]:.2f} at the end (other processes share these cores)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
