"""Benchmark: a study of sampled plants of the uncertain-gain model (b uniform in [0.5, 2.5], tau uniform), the
sampled-map radius each, serially in one process against a LocalCluster of 2 workers (1 thread each).

    python benchmarks/study.py [--samples 10000] [--chunk-size 100] [--workers 2] [--markdown FILE]

Prints the cost per sample, the speed-up and the parallel efficiency on this machine's cores, checks that both
tables are the same bit for bit, and extrapolates to 10^6 samples. Both runs are warm (one process built its
compiled trial before the clock starts; the cluster's workers did a small study first); the cluster's start-up
is timed apart. The simulator inside each sample's batched Jacobian call may use threads of its own.
"""

import argparse
import time

import numpy as np
import tables

import symilc

MODEL = "uncertain_gain"


def main() -> None:
    import distributed

    run = tables.Run.start()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=10_000)
    parser.add_argument("--chunk-size", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2)
    tables.add_markdown_option(parser)
    args = parser.parse_args()
    problem = symilc.load_problem(MODEL)
    options = {"q_filter": 20.0, "seed": 0, "chunk_size": args.chunk_size}
    symilc.study(problem, samples=4, scheduler="serial", **options)   # warm: compiled trial, x_d
    start = time.perf_counter()
    serial = symilc.study(problem, samples=args.samples, scheduler="serial", **options)
    t_serial = time.perf_counter() - start
    start = time.perf_counter()
    cluster = distributed.LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=40)
    client = distributed.Client(cluster)
    symilc.study(problem, samples=4 * args.workers, scheduler=client, **{**options, "chunk_size": 1})
    t_start = time.perf_counter() - start
    start = time.perf_counter()
    parallel = symilc.study(problem, samples=args.samples, scheduler=client, **options)
    t_parallel = time.perf_counter() - start
    client.close()
    cluster.close()
    same = all(np.asarray(serial.columns[k]).tobytes() == np.asarray(parallel.columns[k]).tobytes()
               for k in serial.columns if k != "message") and serial.columns["message"] == parallel.columns["message"]
    per_sample = t_serial / args.samples
    speedup = t_serial / t_parallel
    efficiency = speedup / args.workers
    p, lo, hi = serial.convergence_probability()
    core_hours = 1e6 * per_sample / 3600
    run.emit([tables.Table(
        f"a study of {args.samples} sampled plants of {problem.name!r} (N = {problem.N}), the sampled-map radius "
        f"each: one process against a LocalCluster of {args.workers} workers",
        ("scheduler", "seconds", "ms per sample", "speed-up", "parallel efficiency"),
        [("serial", f"{t_serial:.1f}", f"{1e3 * per_sample:.2f}", "1", "-"),
         (f"LocalCluster({args.workers})", f"{t_parallel:.1f}", f"{1e3 * t_parallel / args.samples:.2f}",
          f"{speedup:.2f}", f"{efficiency:.2f}")],
        (f"the cluster's start-up and warm-up ({t_start:.1f} s) is timed apart",
         f"the two result tables are identical bit for bit: {same}",
         f"P(converge) = {p:.4f} [{lo:.4f}, {hi:.4f}] (95 % Wilson interval) over {len(serial)} samples",
         f"10^6 samples at these costs: {core_hours:.1f} process-hours serially, {core_hours / speedup:.1f} h on "
         f"{args.workers} workers, {core_hours / (64 * efficiency) * 60:.0f} min on 64 workers at the same efficiency "
         f"(Parquet parts of {args.chunk_size} rows)"))], args.markdown)


if __name__ == "__main__":
    main()
