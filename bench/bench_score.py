"""Scoring a full evaluation: ``evaluation.score`` of 17 methods on 549 takes, in 1 thread and
in one per core.

    python bench/bench_score.py [--takes 549] [--frames 217] [--methods 17] [--repeats 2]

``score`` is the part of ``mhad_ext evaluate`` that runs after its workers, in the parent alone:
every metric of every method pooled over all sequences. The data have the size of the
replicated published front set that bench_evaluate.py evaluates (549 takes of about 217 frames,
16 joints): the synthetic subject walking (bench/_motion.py) as the reference, the input and
each method's output the reference plus white noise of its own σ, a few samples missing. The
values do not change the cost.

Rows (wall and CPU seconds, best of ``--repeats``, the two counts taken in turn): ``threads_1``
(one method after the other, as before issue 26's last round) and ``threads_N`` (the default,
one thread per core). ``identical``: the two reports are the same, figure for figure.

Writes bench/results/score.json (atomically).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from _motion import walking_mhad16
from timing import environment, write_results

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results" / "score.json"


def items_of(takes: int, frames: int, methods: int, seed: int = 0) -> list:
    """``takes`` Scored items of ``frames`` frames (MHAD16, mm), ``methods`` outputs each."""
    from mhad_ext.evaluation.score import Scored

    rng = np.random.default_rng(seed)
    motion = walking_mhad16(frames + takes, seed=seed)
    out = []
    for t in range(takes):
        ref = motion[t:t + frames]
        mask = rng.random(ref.shape[:2]) > 0.02
        outputs = {f"m{k:02d}": ref + rng.normal(0.0, 5.0 + 5.0 * k, ref.shape)
                   for k in range(methods)}
        out.append(Scored(f"S01_A01_R{t:04d}", 30.0, ref + rng.normal(0.0, 40.0, ref.shape),
                          mask, ref, np.ones(ref.shape[:2], bool), outputs,
                          {k: 0.001 for k in outputs}))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--takes", type=int, default=549)
    ap.add_argument("--frames", type=int, default=217)
    ap.add_argument("--methods", type=int, default=17)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)

    from mhad_ext.core.skeletons import MHAD16
    from mhad_ext.evaluation.score import score, usable_cores

    items = items_of(args.takes, args.frames, args.methods)
    cores = usable_cores()
    best, reports = {}, {}
    for _ in range(args.repeats):
        for threads in (1, cores):
            w0, c0 = time.perf_counter(), time.process_time()
            reports[threads] = score(items, MHAD16, threads=threads)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            old = best.get(threads)
            if old is None or wall < old["wall_seconds"]:
                best[threads] = {"threads": threads, "wall_seconds": wall, "cpu_seconds": cpu}
    one, many = best[1], best[cores]
    report = {"takes": args.takes, "frames": args.takes * args.frames, "methods": args.methods,
              "repeats": args.repeats, "rows": {"threads_1": one, f"threads_{cores}": many},
              "threads_default": cores,
              "wall_ratio_1_over_default": one["wall_seconds"] / many["wall_seconds"],
              "identical": json.dumps(reports[1], sort_keys=True)
              == json.dumps(reports[cores], sort_keys=True),
              "machine": environment(load_average=list(os.getloadavg()))}
    print(f"score of {args.methods} methods on {args.takes} takes × {args.frames} frames: "
          f"1 thread {one['wall_seconds']:.1f} s wall ({one['cpu_seconds']:.1f} s CPU), "
          f"{cores} threads {many['wall_seconds']:.1f} s ({many['cpu_seconds']:.1f} s CPU); "
          f"identical: {report['identical']}")
    write_results(RESULTS, report)
    return 0 if report["identical"] else 1


if __name__ == "__main__":
    sys.exit(main())
