"""A full ``mhad_ext evaluate`` of a full-size published front set with every method.

    python bench/bench_evaluate.py [--release ../shared/data/mhad-d-mocap-dev] [--work DIR]
                                   [--sequences 549] [--baseline-src DIR]

**Data.** bench_load.py's replicated front release (the S01–S02 sample copied to subjects
S01..S10, the first 549 sequences: 119,119 frames × 16 joints; the real front set has 123,410),
imported with ``import_published``. Built once under ``--work`` and reused.

**Models.** ``mhad_ext evaluate`` runs every registered method only when the autoencoder and
BRACE are given, so both are trained once under ``--work`` (not timed): the autoencoder with
``mhad_ext train-ae --skeleton mhad16`` on the reference of S01 and S02 (``--ae-epochs``, default
3), BRACE with ``mhad_ext train-brace`` (``--brace-epochs``, default 2). Their quality does not
change the cost: every method runs a fixed amount of work per frame (the latent methods a fixed
number of Adam steps), so short training is enough to time them. The scores in this run's report
mean nothing for that reason.

**Rows.** Each runs ``mhad_ext evaluate VERSION_DIR --model AE --brace-model BRACE --out DIR`` in a
child process, as a user types it (``mhad_ext.cli.main``), and records its wall and CPU time
(user + system, the process and its threads), its peak RSS (VmHWM), and the per-method time
table the command prints (the same figures as report.json's ``runtime``):

- ``evaluate``: this code, one process (PyTorch with its default threads);
- ``evaluate_workers_2``: the same with ``--workers 2`` (two processes, one PyTorch thread
  each; the peak RSS of each worker is recorded too);
- ``baseline`` (with ``--baseline-src``, the source tree of an older mhad_ext, e.g.
  ``git archive`` of a commit): the same command on that code, in the same run.

Writes bench/results/evaluate.json (atomically).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))

from bench_load import (  # noqa: E402
    DEFAULT_RELEASE,
    have_release,
    machine,
    replicate_release,
    rss_mb,
)

RESULTS = HERE / "results" / "evaluate.json"
TARGET_S = 300.0               # issue 14: under 5 minutes on 2 cores
TARGET_TKF_A_MS = 0.5          # ms per frame inside the full run


def prepare(release: Path, work: Path, n_sequences: int, ae_epochs: int,
            brace_epochs: int) -> dict:
    """The replicated tree, its import and the two models (each reused when already there)."""
    from mhad_ext.published import import_published

    tree = work / f"release-{n_sequences}"
    if not tree.is_dir():
        replicate_release(release, tree, n_sequences)
    summary = import_published(tree, work / "out", "front")
    if not summary.ok:
        raise SystemExit(summary.format())
    vdir = Path(summary.version_dir)
    ae = work / f"ae-mhad16-{ae_epochs}ep.pt"
    brace = work / f"brace-{brace_epochs}ep.pt"
    cli = [sys.executable, "-m", "mhad_ext"]
    if not ae.is_file():
        subprocess.run([*cli, "train-ae", "--train", str(vdir), "--skeleton", "mhad16",
                        "--subject", "1", "2", "--epochs", str(ae_epochs), "--lr", "3e-4",
                        "--out", str(ae), "--no-progress"], check=True)
    if not brace.is_file():
        subprocess.run([*cli, "train-brace", "--train", str(vdir), "--epochs",
                        str(brace_epochs), "--out", str(brace)], check=True)
    return {"tree": str(tree), "version_dir": str(vdir), "ae_model": str(ae),
            "brace_model": str(brace), "ae_epochs": ae_epochs, "brace_epochs": brace_epochs}


def child(argv: list[str]) -> dict:
    """Run ``mhad_ext`` with ``argv`` here; its times, peak RSS (and its worker processes')
    and method table."""
    import contextlib
    import io

    from timing import WorkerPeaks

    from mhad_ext.cli import main

    rss_before = rss_mb()
    sampler = WorkerPeaks()
    sampler.start()
    log = io.StringIO()
    t0, c0 = time.perf_counter(), os.times()
    with contextlib.redirect_stdout(log):
        rc = main(argv)
    wall, c1 = time.perf_counter() - t0, os.times()
    sampler.stop.set()
    sampler.join()
    if rc:
        raise SystemExit(f"mhad_ext {' '.join(argv)} exited {rc}:\n{log.getvalue()}")
    return {"seconds": round(wall, 2),
            "cpu_seconds": round(c1.user + c1.system - c0.user - c0.system
                                 + c1.children_user + c1.children_system
                                 - c0.children_user - c0.children_system, 2),
            "peak_rss_mb": round(rss_mb("VmHWM")), "rss_before_mb": round(rss_before),
            "worker_peak_rss_mb": sorted(round(v / 1024) for v in sampler.peaks.values() if v),
            "methods": method_table(log.getvalue())}


def method_table(text: str) -> dict:
    """The per-method rows of ``evaluate``'s "time per method" table."""
    rows, inside = {}, False
    for line in text.splitlines():
        if line.startswith("time per method"):
            inside = True
            continue
        parts = line.split()
        if inside and len(parts) == 5 and parts[0] != "method":
            rows[parts[0]] = {"sequences": int(parts[1]), "frames": int(parts[2].replace(",", "")),
                              "seconds": float(parts[3]), "ms_per_frame": float(parts[4])}
        elif inside and parts[:2] == ["all", "methods"]:
            break
    return rows


def run_child(info: dict, out: Path, src: Path, workers: int = 1) -> dict:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(src), str(HERE)])}
    argv = ["evaluate", info["version_dir"], "--model", info["ae_model"], "--brace-model",
            info["brace_model"], "--out", str(out)] + (["--workers", str(workers)]
                                                      if workers > 1 else [])
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(argv)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed:\n{done.stdout}\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--release", type=Path, default=DEFAULT_RELEASE,
                    help="the authors' release (holds Front-Facing/)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/mhad_ext-bench-evaluate"),
                    help="where the replicated tree, its import and the models are kept")
    ap.add_argument("--sequences", type=int, default=549)
    ap.add_argument("--ae-epochs", type=int, default=3)
    ap.add_argument("--brace-epochs", type=int, default=2)
    ap.add_argument("--baseline-src", type=Path,
                    help="source tree of another mhad_ext to time beside this one")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return

    import torch
    from timing import environment, write_results

    if not have_release(args.release):
        return
    args.work.mkdir(parents=True, exist_ok=True)
    info = prepare(args.release, args.work, args.sequences, args.ae_epochs, args.brace_epochs)
    start = machine()
    plan = [("evaluate", REPO, 1), ("evaluate_workers_2", REPO, 2)]
    if args.baseline_src:
        plan.append(("baseline", args.baseline_src, 1))
    rows = {}
    for name, src, workers in plan:
        rows[name] = run_child(info, args.work / f"eval-{name}", src, workers)
        print(f"{name}: {json.dumps(rows[name])}", flush=True)
    with open(Path(info["version_dir"]) / "manifest.json") as f:
        seqs = json.load(f)["stages"]["published"]["sequences"]
    frames = sum(r["n_frames"] for r in seqs.values())
    this = min((rows["evaluate"], rows["evaluate_workers_2"]), key=lambda r: r["seconds"])
    report = {
        "sequences": len(seqs), "frames": frames, **info,
        "environment": environment(torch=torch.__version__, torch_threads=torch.get_num_threads()),
        "machine_at_start": start, "machine_at_end": machine(), "rows": rows,
        "targets": {"under_5_min": this["seconds"] < TARGET_S,
                    "tkf_a_under_0_5_ms_per_frame":
                        this["methods"].get("tkf-a", {}).get("ms_per_frame", 1e9)
                        <= TARGET_TKF_A_MS},
    }
    print(f"\n{len(seqs)} sequences, {frames:,} frames; load average "
          f"{start['load_average_1_5_15']} at start")
    for name, r in rows.items():
        print(f"{name}: {r['seconds']:.1f} s (CPU {r['cpu_seconds']:.1f} s), peak RSS "
              f"{r['peak_rss_mb']} MB, workers' {r['worker_peak_rss_mb']} MB")
        for m, t in r["methods"].items():
            print(f"  {m:<14} {t['seconds']:8.2f} s  {t['ms_per_frame']:7.3f} ms/frame")
    write_results(RESULTS, report)


if __name__ == "__main__":
    main()
