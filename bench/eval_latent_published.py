"""Cross-subject check of the autoencoder paradigms on the authors' published D-Mocap (dev only).

    python bench/eval_latent_published.py [--epochs 100] [--model PATH] [--threads 2]

Needs the shared real samples (``../shared/data``: the published release's S01 and S02 and the
CMU ASF/AMC samples); without them it says so and exits 0.

1. **Training data** (clean mocap only): the CMU ASF/AMC samples built in a temporary folder with
   ``pipelines/cmu_simulated.toml`` (``cmu.skeleton = MHAD16P``, ``cmu.floor = min_foot`` so the
   floor is at y = 0 like the release's frame; field ``clean``), plus the published front set's
   mocap (field ``reference``) of **subject 2 only**. Windows of ``--window`` frames every
   ``--step`` frames: the release's sequences are short (median 188 frames), so the paper's
   240-frame windows would leave out most of them (only 34 windows of S02 at step 120).
2. **Model**: a MHAD16 autoencoder (256 filters × 25 frames) trained for 100 epochs, batch 16,
   Adam lr 3e-4 (at the paper's 1e-3 the loss on this small set jumps up every few dozen
   epochs), α = 0.01, dropout 0.2, seed 0, on 1 torch thread (``--model`` reuses or keeps one).
   Nothing is tuned on subject 1: the latent methods run with their library defaults (chosen
   on S02, see ``mhad_ext.enhance.latent``), the Kalman filters with theirs
   (``mhad_ext.enhance.kalman``; note that those were chosen on the published D-Mocap of S01
   and S02 together, see its docstring).
3. **Evaluation on subject 1** (front D-Mocap ``positions`` against its ``reference``, both in
   the release's root-centred frame, 30 Hz, 16 joints): MPJPE (the paper's per-joint mean
   Euclidean error, frames of all 55 sequences pooled), the per-coordinate RMSE and the mean bone
   length error (per frame) of raw, AE only, TKF (adaptive limits, no RTS), KF-A, TKF-A, TKF-A
   with the bone-length term (weight 1, the training skeleton's lengths scaled to the subject's
   hip height) and TKF-R (the paper has no TKF-R row for MHAD: there is no drop-out). The same
   is printed for subject 2 (its mocap was training data, so that column is in-sample for the
   autoencoder and only a sanity check).

Prints a table and writes bench/results/latent_published.json (atomically).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
RESULTS = REPO / "bench" / "results" / "latent_published.json"
PAPER_CM = {"raw": 8.4, "ae": 6.7, "tkf": 5.6, "kf_a": 5.3, "tkf_a": 4.1}
PAPER_BONE_CM = {"raw": 2.7, "ae": 2.5, "tkf": 1.9, "kf_a": 2.4, "tkf_a": 1.4}
FPS = 30.0
TRAIN_SUBJECT, TEST_SUBJECT = 2, 1
BONE_WEIGHT = 1.0
"""TKF-A with the bone-length term: weight 1 (mm² per mm²), lengths = the training skeleton's
median bone lengths scaled to the subject's hip height (the library default). Chosen on S02."""


def build_training_data(tmp: Path, window: int, step: int):
    """CMU clean mocap (MHAD16P) + S02 published mocap → (windows, fingerprints, published)."""
    import mhad_ext.stages.cmu  # noqa: F401  (registers the stage)
    import mhad_ext.stages.simulate  # noqa: F401
    from mhad_ext.enhance.autoencoder import windows_from_shards
    from mhad_ext.pipeline.config import load_pipeline
    from mhad_ext.pipeline.engine import Build
    from mhad_ext.pipeline.executors import executor
    from mhad_ext.published import import_published

    build = Build(load_pipeline(REPO / "pipelines" / "cmu_simulated.toml",
                                ["cmu.skeleton=MHAD16P", "cmu.floor=min_foot"]),
                  tmp / "cmu", SHARED / "cmu" / "asf_amc")
    build.make_plan()
    with executor("serial") as submit:
        list(build.run(submit, progress=False))
    published = import_published(SHARED / "mhad-d-mocap-dev", tmp / "published", "front")
    import mhad_ext
    pub = mhad_ext.open_dataset(published)
    cmu = mhad_ext.open_dataset(build.version_dir, stage="simulate")
    cmu_w, cmu_used = windows_from_shards([cmu], field="clean", skeleton="mhad16",
                                          window=window, step=step)
    pub_w, pub_used = windows_from_shards([pub], field="reference", skeleton="mhad16",
                                          window=window, step=step, subject=TRAIN_SUBJECT)
    return np.concatenate([cmu_w, pub_w]), cmu_used + pub_used, pub, (len(cmu_w), len(pub_w))


def evaluate(model, sequences):
    """Per method: the pooled (frames of all sequences) MPJPE, RMSE and bone error, and time."""
    from mhad_ext.enhance.kalman import tkf
    from mhad_ext.enhance.latent import ae_only, assisted, kf_a, tkf_r
    from mhad_ext.metrics import bone_length_error_mm, mpjpe_mm, rmse_per_coordinate_mm
    from mhad_ext.skeletons import MHAD16

    outputs = {k: [] for k in ("raw", "ae", "tkf", "kf_a", "tkf_a", "tkf_a_bones", "tkf_r")}
    refs, seconds = [], {k: 0.0 for k in outputs}
    for seq in sequences:
        x, mask = seq.positions.astype(np.float64), seq.mask
        refs.append(np.where(seq.reference_mask[..., None], seq.reference_positions, np.nan))
        outputs["raw"].append(np.where(mask[..., None], x, np.nan))
        t0 = time.perf_counter()
        outputs["ae"].append(ae_only(x, mask, model))
        t1 = time.perf_counter()
        target = tkf(x, fps=FPS, adaptive=True, mask=mask)
        t2 = time.perf_counter()
        outputs["tkf"].append(target)
        outputs["tkf_a"].append(assisted(x, mask, model, target))
        t3 = time.perf_counter()
        outputs["kf_a"].append(kf_a(x, mask, model, fps=FPS))
        t4 = time.perf_counter()
        outputs["tkf_a_bones"].append(assisted(x, mask, model, target, bone_weight=BONE_WEIGHT))
        t5 = time.perf_counter()
        outputs["tkf_r"].append(tkf_r(x, mask, model, fps=FPS))
        t6 = time.perf_counter()
        seconds["ae"] += t1 - t0
        seconds["tkf"] += t2 - t1
        seconds["tkf_a"] += t3 - t1
        seconds["kf_a"] += t4 - t3
        seconds["tkf_a_bones"] += t5 - t4 + t2 - t1
        seconds["tkf_r"] += t6 - t5
    ref = np.concatenate(refs)
    rows = {}
    for k, parts in outputs.items():
        est = np.concatenate(parts)
        rows[k] = {"mpjpe_mm": mpjpe_mm(est, ref), "rmse_per_coordinate_mm":
                   rmse_per_coordinate_mm(est, ref),
                   "bone_length_error_mm": bone_length_error_mm(est, ref, MHAD16),
                   "ms_per_frame": 1000 * seconds[k] / len(ref)}
    return rows, int(len(ref))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--epochs", type=int, default=100)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--lr", type=float, default=3e-4,
                    help="Adam step (default 3e-4: at the paper's 1e-3 the loss on this small "
                         "set jumps up every few dozen epochs)")
    ap.add_argument("--alpha-l1", type=float, default=0.01)
    ap.add_argument("--window", type=int, default=120)
    ap.add_argument("--step", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2, help="torch threads for the evaluation")
    ap.add_argument("--train-threads", type=int, default=1,
                    help="torch threads for training (default 1: on a shared 2-core machine two "
                         "spinning threads per process train several times slower)")
    ap.add_argument("--model", help="reuse (or write, if absent) this model file")
    args = ap.parse_args(argv)
    if not (SHARED / "mhad-d-mocap-dev").is_dir() or not (SHARED / "cmu" / "asf_amc").is_dir():
        print(f"skipped: the shared real samples are not at {SHARED} (development machines only)")
        return 0
    import torch

    from mhad_ext.atomic import write_text_atomic
    from mhad_ext.enhance.autoencoder import MotionModel, train_autoencoder

    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory(prefix="eval_latent_") as tmp:
        windows, used, pub, counts = build_training_data(Path(tmp), args.window, args.step)
        print(f"training windows: {counts[0]} CMU + {counts[1]} S{TRAIN_SUBJECT:02d} = "
              f"{len(windows)} of {args.window} frames")
        t0 = time.perf_counter()
        if args.model and Path(args.model).is_file():
            model = MotionModel.load(args.model, skeleton="mhad16")
            train_s = None
        else:
            torch.set_num_threads(args.train_threads)
            model = train_autoencoder(windows, "mhad16", epochs=args.epochs,
                                      batch_size=args.batch_size, lr=args.lr,
                                      alpha_l1=args.alpha_l1,
                                      seed=args.seed, fingerprints=used, progress=True)
            train_s = time.perf_counter() - t0
            torch.set_num_threads(args.threads)
            if args.model:
                model.save(args.model)
        report = {"paper_cm": PAPER_CM, "paper_bone_cm": PAPER_BONE_CM,
                  "training": {"windows_cmu": counts[0], "windows_subject2": counts[1],
                               "window_frames": args.window, "step_frames": args.step,
                               "epochs": model.hyperparameters["epochs"],
                               "alpha_l1": model.hyperparameters["alpha_l1"],
                               "lr": model.hyperparameters["lr"],
                               "seed": model.hyperparameters["seed"],
                               "final_loss": model.training["history"][-1],
                               "hip_height_train_mm": model.hip_height_mm,
                               "seconds": train_s},
                  "machine": {"python": platform.python_version(), "torch": torch.__version__,
                              "threads": torch.get_num_threads()}}
        for subject in (TEST_SUBJECT, TRAIN_SUBJECT):
            seqs = list(pub.filter(subject=subject))
            rows, n_frames = evaluate(model, seqs)
            report[f"subject{subject}"] = {"sequences": len(seqs), "frames": n_frames,
                                           "methods": rows}
    print(f"\nMPJPE (mm) on the published front D-Mocap; autoencoder trained on CMU + "
          f"S{TRAIN_SUBJECT:02d} mocap")
    print(f"{'method':11s} {'S01 MPJPE':>10s} {'RMSE':>7s} {'bone':>7s} {'ms/frame':>9s}"
          f" {'S02 (in-sample AE)':>19s} {'paper cm':>9s}")
    for k, a in report["subject1"]["methods"].items():
        b = report["subject2"]["methods"][k]
        paper = f"{PAPER_CM[k]:9.1f}" if k in PAPER_CM else f"{'-':>9s}"
        print(f"{k:11s} {a['mpjpe_mm']:10.1f} {a['rmse_per_coordinate_mm']:7.1f} "
              f"{a['bone_length_error_mm']:7.1f} {a['ms_per_frame']:9.3f} {b['mpjpe_mm']:19.1f} "
              f"{paper}")
    write_text_atomic(RESULTS, json.dumps(report, indent=2) + "\n")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
