"""What fewer Adam steps would cost the latent methods' figures on the published front set.

    python bench/bench_latent_steps.py [--model-dir DIR] [--steps 45 40 30] [--threads 2]
                                       [eval_latent_published.py's training options]

Issue 26.3 asks for TKF-A at ≤ 0.15 ms per frame inside a full evaluation, and suggests "fewer
iterations where they have converged (a stated tolerance, with the figures unchanged to
0.1 mm)". This measures whether the latent optimisation has converged by its 50th step, in the
figures a user cites, not in the output alone (bench_latent.py's
``tkf_a_fewer_steps_rms_change_mm``).

**Setting** (dev only: needs ``../shared/data``, else says so and exits 0): the same as
experiments/eval_latent_published.py, whose figures docs/results.md cites. The published front
D-Mocap of S01 and S02 (110 sequences), cross-subject: each subject's autoencoder trained on the
CMU samples + the other subject's mocap, 100 epochs (``--model-dir`` keeps the two fold models
and reuses them when trained on the same data with the same settings). One ``evaluate_dataset``
runs kf-a, tkf-a and tkf-a-bones at their defaults (50 steps of lr 0.01) and each variant below
beside them (``extra_methods``, the same method with other ``iterations`` / ``lr``):

- ``k_steps``: k steps of lr 0.01, k in ``--steps`` (default 45, 40, 30): stopping early;
- ``25_steps_double_lr``: half the steps at twice the step size (lr 0.02), so that Adam's
  units can travel as far as in 50 steps (an Adam step moves a unit by about lr).

Rows, per variant: its ms per frame (the report's ``runtime``, one process, ``--threads``
PyTorch threads), MPJPE, and the largest |difference| of any of its mm figures from its
default's (bench/diff_reports.py's figures and units: per-joint MPJPE, RMSE, bone errors, the
eight body regions...), with that figure's name; ``within_0_1_mm`` says whether it would pass
issue 26's tolerance.

Writes bench/results/latent_steps.json (atomically).
"""
from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(REPO / "experiments"))

from diff_reports import figures, unit_of  # noqa: E402
from timing import environment, write_results  # noqa: E402

RESULTS = HERE / "results" / "latent_steps.json"
LATENT = ("kf-a", "tkf-a", "tkf-a-bones")
TOLERANCE_MM = 0.1


def variants(steps) -> dict:
    """{label: {'iterations', 'lr'}} of the variants besides the default."""
    from mhad_ext.methods.latent import DEFAULT_ITERATIONS, DEFAULT_LR

    out = {f"{k}_steps": {"iterations": k, "lr": DEFAULT_LR} for k in steps}
    half = DEFAULT_ITERATIONS // 2
    out[f"{half}_steps_double_lr"] = {"iterations": half, "lr": 2 * DEFAULT_LR}
    return out


def largest_mm_change(base: dict, new: dict) -> tuple[float, str]:
    """(largest |difference| [mm], its figure) over the mm figures of two methods' scores."""
    a, b = figures(base), figures(new)
    worst = (0.0, "")
    for key in sorted(set(a) & set(b)):
        if unit_of(key) == "mm" and abs(a[key] - b[key]) > worst[0]:
            worst = (abs(a[key] - b[key]), "/".join(key))
    return worst


def main(argv=None) -> int:
    from eval_latent_published import SHARED, build_data, fold_settings, fold_training, parser

    ap = parser()            # eval_latent_published's training options, --model-dir, --threads
    ap.description = __doc__.split("\n\n")[0]
    ap.add_argument("--steps", type=int, nargs="+", default=[45, 40, 30])
    ap.add_argument("--results", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    if not (SHARED / "mhad-d-mocap-dev").is_dir() or not (SHARED / "cmu" / "asf_amc").is_dir():
        print(f"skipped: the shared real samples are not at {SHARED} (development machines only)")
        return 0
    import torch

    from mhad_ext.evaluation import evaluate_dataset
    from mhad_ext.methods.latent import DEFAULT_ITERATIONS, DEFAULT_LR
    from mhad_ext.methods.registry import METHODS

    torch.set_num_threads(args.threads)
    table = variants(args.steps)
    extra = {f"{m}@{label}": dataclasses.replace(
        METHODS[m], name=f"{m}@{label}", options={**METHODS[m].options, **opts})
        for m in LATENT for label, opts in table.items()}
    with tempfile.TemporaryDirectory(prefix="latent_steps_") as tmp:
        cmu, published = build_data(Path(tmp))
        out = Path(args.out) if args.out else Path(tmp) / "evaluation"
        r = evaluate_dataset(published, methods=list(LATENT) + list(extra), cross_subject=True,
                             out_dir=out, extra_methods=extra,
                             ae_training=fold_settings(args, cmu))
        counts = json.loads((out / "report.json").read_text())
    if r["skipped"]:
        print(f"skipped methods: {r['skipped']}", file=sys.stderr)
        return 1
    methods = r["results"]
    rows = {}
    for m in LATENT:
        base = methods[m]
        rows[m] = {"default": {"iterations": DEFAULT_ITERATIONS, "lr": DEFAULT_LR,
                               "ms_per_frame": base["ms_per_frame"], "mpjpe_mm": base["mpjpe_mm"]}}
        for label, opts in table.items():
            v = methods[f"{m}@{label}"]
            change, where = largest_mm_change(base, v)
            rows[m][label] = {**opts, "ms_per_frame": v["ms_per_frame"],
                              "mpjpe_mm": v["mpjpe_mm"],
                              "mpjpe_change_mm": v["mpjpe_mm"] - base["mpjpe_mm"],
                              "largest_mm_change": change, "largest_mm_change_figure": where,
                              "within_0_1_mm": change <= TOLERANCE_MM}
    report = {"setting": "published front D-Mocap S01 + S02 (110 sequences), cross-subject "
                         "autoencoders (experiments/eval_latent_published.py's training)",
              "sequences": counts["n_sequences"], "frames": counts["n_frames"],
              "training": {f"heldout_S{s:02d}": fold_training(f["ae"])
                           for s, f in sorted(r["fold_models"].items())},
              "tolerance_mm": TOLERANCE_MM, "rows": rows,
              "any_variant_within_tolerance": any(v["within_0_1_mm"] for row in rows.values()
                                                  for k, v in row.items() if k != "default"),
              "environment": environment(torch=torch.__version__,
                                         torch_threads=torch.get_num_threads())}
    write_results(args.results, report)
    print(f"{'method / variant':28s} {'ms/frame':>9s} {'MPJPE':>8s} {'ΔMPJPE':>8s} "
          f"{'largest Δ mm':>13s}  figure")
    for m, row in rows.items():
        for label, v in row.items():
            extra_cols = ("" if label == "default" else
                          f" {v['mpjpe_change_mm']:+8.2f} {v['largest_mm_change']:13.2f}  "
                          f"{v['largest_mm_change_figure']}")
            print(f"{m + ' ' + label:28s} {v['ms_per_frame']:9.3f} {v['mpjpe_mm']:8.2f}"
                  + extra_cols)
    print(f"wrote {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
