"""Cross-subject check of the autoencoder paradigms on the authors' published D-Mocap (dev only).

    python experiments/eval_latent_published.py [--epochs 100] [--model-dir DIR] [--out DIR]
                                          [--threads 2]

Needs the shared real samples (``../shared/data``: the published release's S01 and S02 and the
CMU ASF/AMC samples); without them it says so and exits 0. The training and the evaluation are
the library's (``mhad_ext evaluate --cross-subject --ae-train CMU``): this script only prepares
the data, and prints and stores the figures.

1. **Training data** (clean mocap only), per held-out subject (two folds, S01 and S02): the CMU
   ASF/AMC samples built in a temporary folder with ``pipelines/cmu_simulated.toml``
   (``cmu.skeleton = MHAD16P``, ``cmu.floor = min_foot`` so the floor is at y = 0 like the
   release's frame; field ``clean``), plus the published front set's mocap (field
   ``reference``) of **the other subject only** (:func:`mhad_ext.evaluation.cross_subject_ae`).
   Windows of ``--window`` frames every ``--step`` frames: the release's sequences are short
   (median 188 frames), so the paper's 240-frame windows would leave out most of them (only 34
   windows of S02 at step 120).
2. **Model**: a MHAD16 autoencoder (256 filters × 25 frames) per fold, trained for 100 epochs,
   batch 16, Adam lr 3e-4 (at the paper's 1e-3 the loss on this small set jumps up every few
   dozen epochs), α = 0.01, dropout 0.2, seed 0, on ``--train-threads`` torch threads
   (``--model-dir`` keeps the fold models and reuses one only if it was trained on the same data
   with the same settings). Nothing is tuned on the held-out subject: the latent methods run
   with their library defaults (chosen on S02 with a model trained on CMU + S02, see
   ``mhad_ext.methods.latent``; so for the S02 column they are not independent of the
   subject), the Kalman filters with theirs (``mhad_ext.methods.kalman``; chosen on the
   published D-Mocap of S01 and S02 together, see its docstring).
3. **Evaluation** of each subject with its own fold's model
   (:func:`mhad_ext.evaluation.evaluate_dataset` with ``cross_subject=True``; front D-Mocap
   ``positions`` against its ``reference``, both in the release's root-centred frame, 30 Hz, 16
   joints): MPJPE (the paper's per-joint mean Euclidean error, frames of all 55 sequences of the
   subject pooled), the per-coordinate RMSE and the mean bone length error (per frame) of raw,
   AE only, TKF (adaptive limits, no RTS), KF-A, TKF-A, TKF-A with the bone-length term
   (``tkf-a-bones``: weight 1, the training skeleton's lengths scaled to the subject's hip
   height) and TKF-R (the paper has no TKF-R row for MHAD: there is no drop-out). Both columns
   are out-of-sample for the autoencoder.

Prints a table and writes experiments/results/latent_published.json (atomically) and the full report
(report.md, report.json, figures, the fold models under models/) into ``--out`` (default: a
temporary folder, removed afterwards).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
RESULTS = REPO / "experiments" / "results" / "latent_published.json"
PAPER_CM = {"raw": 8.4, "ae": 6.7, "tkf": 5.6, "kf_a": 5.3, "tkf_a": 4.1}
PAPER_BONE_CM = {"raw": 2.7, "ae": 2.5, "tkf": 1.9, "kf_a": 2.4, "tkf_a": 1.4}
METHODS = ("raw", "ae", "tkf", "kf-a", "tkf-a", "tkf-a-bones", "tkf-r", "tkf-r-keep")


def build_data(tmp: Path) -> tuple[Path, Path]:
    """(the CMU simulate stage folder with clean MHAD16P mocap, the published front version)."""
    import mhad_ext
    from mhad_ext.stages.importer import import_published

    cmu = mhad_ext.build(REPO / "pipelines" / "cmu_simulated.toml", out=tmp / "cmu",
                         raw_root=SHARED / "cmu" / "asf_amc", stage="simulate",
                         overrides=["cmu.skeleton=MHAD16P", "cmu.floor=min_foot"])
    published = import_published(SHARED / "mhad-d-mocap-dev", tmp / "published", "front")
    return cmu.version_dir / "simulate", Path(published)


def fold_training(model) -> dict:
    """What one fold's model was trained on and how (from what it recorded)."""
    t, h = model.training, model.hyperparameters
    cmu = [u for u in t["fingerprints"] if u["field"] == "clean"]
    return {"held_out_subject": t["held_out_subject"],
            "windows_cmu": sum(u["windows"] for u in cmu),
            "windows_other_subject": t["windows"] - sum(u["windows"] for u in cmu),
            "window_frames": h["window_frames"], "step_frames": t["step_frames"],
            "epochs": h["epochs"], "alpha_l1": h["alpha_l1"], "lr": h["lr"], "seed": h["seed"],
            "final_loss": t["history"][-1], "hip_height_train_mm": model.hip_height_mm,
            "seconds": t.get("seconds"), "torch_threads": t.get("torch_threads")}


def fold_settings(args, cmu: Path) -> dict:
    """The keywords of ``cross_subject_ae`` (``evaluate_dataset``'s ``ae_training``) for this
    script's parsed ``args`` and the CMU stage ``cmu``: bench/bench_latent_steps.py trains with
    them too, so both reuse the fold models of one ``--model-dir``."""
    return {"extra_train": [cmu], "epochs": args.epochs, "window_frames": args.window,
            "step_frames": args.step, "lr": args.lr, "batch_size": args.batch_size,
            "alpha_l1": args.alpha_l1, "seed": args.seed, "train_threads": args.train_threads,
            "progress": True, **({"model_dir": Path(args.model_dir)} if args.model_dir else {})}


def parser() -> argparse.ArgumentParser:
    """This script's options (bench/bench_latent_steps.py adds its own to them)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--epochs", type=int, default=100)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--lr", type=float, default=3e-4,
                    help="Adam step (default 3e-4: at the paper's 1e-3 the loss on this small "
                         "set jumps up every few dozen epochs)")
    ap.add_argument("--alpha-l1", type=float, default=0.01)
    ap.add_argument("--window", type=int, default=120, help="training window [frames]")
    ap.add_argument("--step", type=int, default=20, help="step between windows [frames]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2, help="torch threads for the evaluation")
    ap.add_argument("--train-threads", type=int, default=1,
                    help="torch threads for training (default 1: on a shared 2-core machine two "
                         "spinning threads per process train several times slower)")
    ap.add_argument("--model-dir", help="keep the fold models here (ae_heldout_S<NN>.pt) and "
                    "reuse those trained on the same data with the same settings")
    ap.add_argument("--out", help="report folder to keep (default: temporary)")
    return ap


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    if not (SHARED / "mhad-d-mocap-dev").is_dir() or not (SHARED / "cmu" / "asf_amc").is_dir():
        print(f"skipped: the shared real samples are not at {SHARED} (development machines only)")
        return 0
    import torch

    from mhad_ext.core.atomic import write_text_atomic
    from mhad_ext.evaluation import evaluate_dataset

    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory(prefix="eval_latent_") as tmp:
        cmu, published = build_data(Path(tmp))
        out = Path(args.out) if args.out else Path(tmp) / "evaluation"
        r = evaluate_dataset(published, methods=METHODS, cross_subject=True, out_dir=out,
                             ae_training=fold_settings(args, cmu))
    if r["skipped"]:
        print(f"skipped methods: {r['skipped']}", file=sys.stderr)
        return 1
    report = {"paper_cm": PAPER_CM, "paper_bone_cm": PAPER_BONE_CM,
              "training": {f"heldout_S{s:02d}": fold_training(m["ae"])
                           for s, m in sorted(r["fold_models"].items())},
              "machine": {"python": platform.python_version(), "torch": torch.__version__,
                          "threads": torch.get_num_threads()}}
    for label, part in r["per_subject"].items():
        report[f"subject{int(label[1:])}"] = {
            "sequences": part["n_sequences"], "frames": part["n_frames"],
            "methods": {m.replace("-", "_"): {"mpjpe_mm": v["mpjpe_mm"],
                                              "rmse_per_coordinate_mm": v["rmse_coord_mm"],
                                              "bone_length_error_mm": v["bone_error_mm"],
                                              "ms_per_frame": v["ms_per_frame"]}
                        for m, v in part["methods"].items()}}
    print("\nMPJPE (mm) on the published front D-Mocap, cross-subject: each subject's "
          "autoencoder trained on CMU + the other subject's mocap")
    print(f"{'method':12s} {'S01 MPJPE':>10s} {'RMSE':>7s} {'bone':>7s} {'ms/frame':>9s}"
          f" {'S02 MPJPE':>10s} {'RMSE':>7s} {'bone':>7s} {'paper cm':>9s}")
    for k, a in report["subject1"]["methods"].items():
        b = report["subject2"]["methods"][k]
        paper = f"{PAPER_CM[k]:9.1f}" if k in PAPER_CM else f"{'-':>9s}"
        print(f"{k:12s} {a['mpjpe_mm']:10.1f} {a['rmse_per_coordinate_mm']:7.1f} "
              f"{a['bone_length_error_mm']:7.1f} {a['ms_per_frame']:9.3f} {b['mpjpe_mm']:10.1f} "
              f"{b['rmse_per_coordinate_mm']:7.1f} {b['bone_length_error_mm']:7.1f} {paper}")
    write_text_atomic(RESULTS, json.dumps(report, indent=2) + "\n")
    print(f"wrote {RESULTS}" + (f"; report in {args.out}" if args.out else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
