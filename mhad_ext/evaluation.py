"""The evaluation of enhancement methods: run them on a dataset, score them against its
reference, and write ``report.md``, ``report.json`` and figures.

Methods are registered in :data:`METHODS` by name (``raw``, ``kf``, ``kf-rts``, ``tkf``,
``tkf-rts``, and, when their modules and models are available, ``ae``, ``kf-a``, ``tkf-a``,
``tkf-r`` and our own enhancer). Each takes the primary field (T, J, 3) mm with its mask and
returns (T, J, 3) mm. Every metric uses only samples where both the method's output and the
reference are valid; sequences are concatenated with a NaN frame between them, so per-frame
metrics pool all frames and speeds never span two sequences.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import metrics
from .enhance import kalman
from .errors import MhadExtError
from .skeletons import Skeleton

# The paper's Table 2 (cm): corrupted / AE / TKF / KF-A / TKF-A / TKF-R per condition.
PAPER_TABLE2_CM = {
    "awgn100": {"raw": 9.9, "ae": 3.4, "tkf": 3.0, "kf-a": 3.1, "tkf-a": 2.8},
    "awgn70": {"raw": 7.1, "ae": 3.3, "tkf": 2.7, "kf-a": 2.9, "tkf-a": 2.7},
    "dropout50": {"raw": 18.2, "ae": 4.1, "tkf": 4.1, "kf-a": 3.4, "tkf-r": 2.6},
    "dropout25": {"raw": 9.5, "ae": 3.0, "tkf": 3.6, "kf-a": 2.8, "tkf-r": 2.1},
    "mhad": {"raw": 8.4, "ae": 6.7, "tkf": 5.6, "kf-a": 5.3, "tkf-a": 4.1},
}
PAPER_TABLE3_MHAD_CM = {"raw": 2.7, "ae": 2.5, "tkf": 1.9, "kf-a": 2.4, "tkf-a": 1.4}
PAPER_TKF_A_MS_PER_FRAME = 180.0     # GTX 1080 + MATLAB


@dataclass(frozen=True)
class Method:
    """An enhancement method: ``run(x_mm, mask, ctx) -> (T, J, 3) mm``."""

    name: str
    run: Callable
    needs: tuple[str, ...] = ()         # models it needs: "ae", "ours"
    description: str = ""


@dataclass
class EvalContext:
    """What a method may use besides the input: frame rate, skeleton, models, camera."""

    fps: float
    skeleton: Skeleton
    models: dict = field(default_factory=dict)
    camera_centre_mm: np.ndarray | None = None
    params: dict = field(default_factory=dict)


def _kalman(rts: bool, tobit: bool):
    def run(x, mask, ctx: EvalContext):
        p = ctx.params
        kw = dict(fps=ctx.fps, q=p.get("q", kalman.DEFAULT_Q_MM2_S3),
                  r=p.get("r", kalman.DEFAULT_R_MM2), mask=mask, rts=rts)
        if tobit:
            return kalman.tkf(x, adaptive=kalman.AdaptiveLimits(
                c=p.get("tkf_c", 0.05), window_frames=p.get("tkf_window_frames", 60)), **kw)
        return kalman.kf(x, **kw)
    return run


METHODS: dict[str, Method] = {}


def register_method(method: Method) -> Method:
    METHODS[method.name] = method
    return method


register_method(Method("raw", lambda x, mask, ctx: np.where(mask[..., None], x, np.nan),
                       description="the input, unchanged"))
register_method(Method("kf", _kalman(False, False), description="constant-velocity Kalman filter"))
register_method(Method("kf-rts", _kalman(True, False), description="KF + RTS smoother"))
register_method(Method("tkf", _kalman(False, True),
                       description="Tobit KF with adaptive limits (Allik et al.; Loumponias et al.)"))
register_method(Method("tkf-rts", _kalman(True, True), description="Tobit KF + RTS smoother"))


def _load_optional_methods() -> None:
    """Register the model-based methods whose modules are installed (torch is optional)."""
    for module in ("mhad_ext.enhance.methods_ae", "mhad_ext.enhance.methods_ours"):
        try:
            __import__(module)
        except ImportError:
            pass


DEFAULT_METHODS = ("raw", "kf", "kf-rts", "tkf", "tkf-rts", "ae", "kf-a", "tkf-a", "tkf-r",
                   "brace-nomodel", "brace")


def camera_centre_of(seq) -> np.ndarray | None:
    """The camera centre (3,) mm in the sequence's frame, if its metadata tell it."""
    try:
        from .enhance.ours import camera_centre_for_sequence

        return camera_centre_for_sequence(seq)
    except (ImportError, ValueError):
        return None


@dataclass
class Scored:
    """One sequence's input, reference and every method's output (all mm)."""

    seq_id: str
    fps: float
    x: np.ndarray
    mask: np.ndarray
    ref: np.ndarray
    ref_mask: np.ndarray
    outputs: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)


def filter_params_for(attrs: dict, params: dict | None = None) -> dict:
    """Filter parameters for a sequence: the known measurement noise of a simulated corruption
    (r = σ², the model knowledge a filter designer has) unless ``params`` set r explicitly."""
    out = dict(params or {})
    sigma = (attrs.get("corruption") or {}).get("sigma_mm")
    if sigma and "r" not in out:
        out["r"] = float(sigma) ** 2
    return out


#: the models each model-based method needs, known even when its module cannot be imported (so a
#: report says the same thing with or without the optional PyTorch installed)
MODEL_NEEDS = {"ae": ("ae",), "kf-a": ("ae",), "tkf-a": ("ae",), "tkf-r": ("ae",),
               "brace": ("brace",)}


def run_methods(x, mask, ctx: EvalContext, names) -> tuple[dict, dict, dict]:
    """(outputs, seconds, skipped reasons) of the methods ``names`` on one sequence."""
    _load_optional_methods()
    outputs, seconds, skipped = {}, {}, {}
    for name in names:
        m = METHODS.get(name)
        needs = m.needs if m is not None else MODEL_NEEDS.get(name, ())
        missing = [n for n in needs if n not in ctx.models]
        if m is None and not missing:
            skipped[name] = "not available (its module or optional dependency is missing)"
            continue
        if missing:
            how = {"ae": "--model (mhad_ext train-ae)", "brace": "--brace-model or --cross-subject"}
            skipped[name] = (f"needs a trained {' and '.join(missing)} model ("
                             + ", ".join(how.get(n, n) for n in missing) + ")")
            continue
        t0 = time.perf_counter()
        try:
            out = np.asarray(m.run(np.asarray(x, np.float64), mask, ctx), dtype=np.float64)
        except (ValueError, MhadExtError) as e:   # cannot run on this data: say why, go on
            skipped[name] = f"cannot run on this data: {e}"
            continue
        seconds[name] = time.perf_counter() - t0
        outputs[name] = out
    return outputs, seconds, skipped


def _concat(arrays: list[np.ndarray]) -> np.ndarray:
    pad = np.full((1,) + arrays[0].shape[1:], np.nan if arrays[0].dtype.kind == "f" else False,
                  dtype=arrays[0].dtype)
    return np.concatenate([a for arr in arrays for a in (arr, pad)][:-1])


def score(items: list[Scored], skeleton: Skeleton) -> dict:
    """Pooled metrics per method over all ``items`` (see the module docstring)."""
    names = [n for n in items[0].outputs]
    ref = _concat([i.ref for i in items])
    ref_mask = _concat([i.ref_mask for i in items])
    frames = sum(len(i.x) for i in items)
    fps = float(np.median([i.fps for i in items]))
    has_angles = all(j in skeleton.joint_names for j in ("MidHip", "LHip", "RHip", "LKnee",
                                                         "RKnee", "LAnkle", "RAnkle", "Neck"))
    has_quadrants = all(j in skeleton.joint_names for q in metrics.QUADRANTS.values() for j in q)
    out = {}
    for name in names:
        est = _concat([i.outputs[name] for i in items])
        r = {"mpjpe_mm": metrics.mpjpe_mm(est, ref, mask_ref=ref_mask),
             "rmse_coord_mm": metrics.rmse_per_coordinate_mm(est, ref, mask_ref=ref_mask),
             "per_joint_mpjpe_mm": metrics.mpjpe_mm(est, ref, mask_ref=ref_mask,
                                                    per_joint=True).tolist(),
             "bone_error_mm": metrics.bone_length_error_mm(est, ref, skeleton, mask_ref=ref_mask),
             "gross_fraction": float(np.mean(np.linalg.norm(est - ref, axis=-1)[
                 metrics.valid_pairs(est, ref, mask_ref=ref_mask)] > 200.0)),
             "coverage": float(metrics.valid_pairs(est, ref, mask_ref=ref_mask).sum()
                               / max(ref_mask.sum(), 1))}
        if has_angles:
            r["angle_error_deg"] = metrics.angle_error_deg(est, ref, skeleton, mask_ref=ref_mask)
        if has_quadrants:
            r["quadrants"] = metrics.quadrant_analysis(est, ref, fps, skeleton, mask_ref=ref_mask)
        secs = sum(i.seconds.get(name, 0.0) for i in items)
        r["ms_per_frame"] = 1000.0 * secs / max(frames, 1)
        out[name] = r
    return out


def condition_of(dataset: str, attrs: dict) -> str | None:
    """Which of the paper's Table 2 rows a dataset corresponds to, if any."""
    c = attrs.get("corruption") or {}
    if c:
        if c.get("sigma_mm") in (70.0, 100.0) and not c.get("dropout_rate"):
            return f"awgn{int(c['sigma_mm'])}"
        if c.get("dropout_rate") in (0.25, 0.5) and not c.get("sigma_mm"):
            return f"dropout{int(round(c['dropout_rate'] * 100))}"
        return None
    return "mhad" if "mhad" in dataset.lower() else None


def _cm(v_mm: float) -> str:
    return "–" if v_mm is None or not np.isfinite(v_mm) else f"{v_mm / 10:.2f}"


def render_report(results: dict, *, title: str, condition: str | None, skipped: dict,
                  skeleton: Skeleton, n_sequences: int, n_frames: int, notes=()) -> str:
    """report.md: tables shaped like the paper's Tables 1–6, ours beside the paper's."""
    paper = PAPER_TABLE2_CM.get(condition or "", {})
    lines = [f"# Evaluation: {title}", "",
             f"{n_sequences} sequences, {n_frames:,} frames, {skeleton.n_joints} joints. "
             "Errors are against the dataset's reference, over samples valid in both; MPJPE is "
             "the per-joint mean Euclidean error averaged over joints (the paper's definition), "
             "RMSE is per coordinate.", ""]
    if condition:
        lines += [f"Paper condition: **{condition}** (Lannan et al. 2022, Table 2).", ""]
    lines += list(notes) + ([""] if notes else [])
    if "raw" in results:
        lines += ["## Table 1: per-joint error of the input (mm)", "",
                  "| joint | raw | " + " | ".join(m for m in results if m != "raw") + " |",
                  "|---|---|" + "---|" * (len(results) - 1)]
        for j, name in enumerate(skeleton.joint_names):
            lines.append(f"| {name} | {results['raw']['per_joint_mpjpe_mm'][j]:.1f} | " + " | ".join(
                f"{results[m]['per_joint_mpjpe_mm'][j]:.1f}" for m in results if m != "raw") + " |")
        lines.append("")
    lines += ["## Table 2: joint position error (cm)", "",
              "| method | MPJPE | RMSE per coordinate | paper | gap (MPJPE − paper) | > 200 mm | coverage |",
              "|---|---|---|---|---|---|---|"]
    for m, r in results.items():
        p = paper.get(m)
        gap = "–" if p is None else f"{r['mpjpe_mm'] / 10 - p:+.2f}"
        lines.append(f"| {m} | {_cm(r['mpjpe_mm'])} | {_cm(r['rmse_coord_mm'])} | "
                     f"{'–' if p is None else p} | {gap} | {100 * r['gross_fraction']:.1f} % | "
                     f"{100 * r['coverage']:.0f} % |")
    for m, why in skipped.items():
        lines.append(f"| {m} | skipped: {why} | | {paper.get(m, '–')} | | | |")
    lines += ["", "For the AWGN conditions the paper's \"corrupted\" column matches a per-coordinate "
              "RMSE, not a mean Euclidean error (about 1.6× larger); compare the columns "
              "accordingly.", ""]
    lines += ["## Table 3: bone length error (cm)", "", "| method | ours | paper (MHAD) |",
              "|---|---|---|"]
    for m, r in results.items():
        p = PAPER_TABLE3_MHAD_CM.get(m) if condition == "mhad" else None
        lines.append(f"| {m} | {_cm(r['bone_error_mm'])} | {'–' if p is None else p} |")
    lines.append("")
    if all("angle_error_deg" in r for r in results.values()) and results:
        angles = list(metrics.ANGLES)
        lines += ["## Table 4: joint angle error (degrees)", "",
                  "| method | " + " | ".join(a.replace("_", " ") for a in angles) + " | mean |",
                  "|---|" + "---|" * (len(angles) + 1)]
        for m, r in results.items():
            a = r["angle_error_deg"]
            lines.append(f"| {m} | " + " | ".join(f"{a[k]:.1f}" for k in angles)
                         + f" | {a['mean']:.1f} |")
        lines.append("")
    lines += ["## Table 5: runtime", "", "| method | ms per frame (2 CPU cores) |", "|---|---|"]
    for m, r in results.items():
        lines.append(f"| {m} | {r['ms_per_frame']:.3f} |")
    lines += [f"| tkf-a (paper, GTX 1080 + MATLAB) | {PAPER_TKF_A_MS_PER_FRAME:g} |", ""]
    if all("quadrants" in r for r in results.values()) and results:
        quads = list(next(iter(results.values()))["quadrants"])
        lines += ["## Table 6: body quadrants (MPJPE cm; reference mean speed mm/s)", "",
                  "| method | " + " | ".join(quads) + " |", "|---|" + "---|" * len(quads)]
        first = next(iter(results.values()))["quadrants"]
        lines.append("| reference speed (mm/s) | " + " | ".join(
            f"{first[q]['mean_speed_mm_s']:.0f}" for q in quads) + " |")
        for m, r in results.items():
            lines.append(f"| {m} | " + " | ".join(_cm(r["quadrants"][q]["mpjpe_mm"])
                                                  for q in quads) + " |")
        lines.append("")
    lines += ["Figures: `figures/per_joint_error.png`, `figures/trajectory.png`, "
              "`figures/skeletons.png`.", ""]
    return "\n".join(lines)


def write_report(out_dir: Path, items: list[Scored], results: dict, *, title: str,
                 condition: str | None, skipped: dict, skeleton: Skeleton, notes=()) -> Path:
    """Write report.md, report.json and figures/ into ``out_dir`` (atomically per file)."""
    from .atomic import write_text_atomic

    out_dir = Path(out_dir)
    n_frames = sum(len(i.x) for i in items)
    md = render_report(results, title=title, condition=condition, skipped=skipped,
                       skeleton=skeleton, n_sequences=len(items), n_frames=n_frames, notes=notes)
    write_text_atomic(out_dir / "report.md", md)
    doc = {"title": title, "condition": condition, "n_sequences": len(items),
           "n_frames": n_frames, "joint_names": list(skeleton.joint_names),
           "methods": {m: {k: v for k, v in r.items() if k != "ms_per_frame"}
                       for m, r in results.items()},
           "runtime": {m: {"ms_per_frame": r["ms_per_frame"]} for m, r in results.items()},
           "skipped": skipped,
           "paper": {"table2_cm": PAPER_TABLE2_CM.get(condition or ""),
                     "table3_mhad_cm": PAPER_TABLE3_MHAD_CM if condition == "mhad" else None}}
    write_text_atomic(out_dir / "report.json", json.dumps(doc, indent=1, default=_jsonable) + "\n")
    _figures(out_dir / "figures", items, results, skeleton)
    return out_dir


def _jsonable(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, tuple):
        return list(v)
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def _figures(fig_dir: Path, items: list[Scored], results: dict, skeleton: Skeleton) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .atomic import atomic_path

    fig_dir.mkdir(parents=True, exist_ok=True)
    names = list(results)
    best = min((m for m in names if m != "raw"), key=lambda m: results[m]["mpjpe_mm"],
               default="raw")

    def save(fig, name):
        with atomic_path(fig_dir / name) as tmp:
            fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(11, 4))
    width = 0.8 / max(len(names), 1)
    for k, m in enumerate(names):
        ax.bar(np.arange(skeleton.n_joints) + k * width, results[m]["per_joint_mpjpe_mm"], width,
               label=m)
    ax.set_xticks(np.arange(skeleton.n_joints) + 0.4 - width / 2, skeleton.joint_names,
                  rotation=60, ha="right")
    ax.set_ylabel("MPJPE (mm)")
    ax.legend(ncol=min(len(names), 5), fontsize=8)
    ax.set_title("Per-joint error")
    save(fig, "per_joint_error.png")

    item = max(items, key=lambda i: len(i.x))
    joint = int(np.argmax(results["raw"]["per_joint_mpjpe_mm"])) if "raw" in results else 0
    t = np.arange(len(item.x)) / item.fps
    fig, axes = plt.subplots(3, 1, figsize=(10, 6), sharex=True)
    for a, ax in enumerate(axes):
        ax.plot(t, item.ref[:, joint, a], "k-", lw=1.5, label="reference")
        ax.plot(t, np.where(item.mask[:, joint], item.x[:, joint, a], np.nan), ".", ms=3,
                color="tab:red", label="input")
        ax.plot(t, item.outputs[best][:, joint, a], "-", color="tab:blue", lw=1, label=best)
        ax.set_ylabel(f"{'xyz'[a]} (mm)")
    axes[0].legend(fontsize=8, ncol=3)
    axes[0].set_title(f"{item.seq_id}, joint {skeleton.joint_names[joint]}")
    axes[-1].set_xlabel("time (s)")
    save(fig, "trajectory.png")

    frame = len(item.x) // 2
    fig, axes = plt.subplots(1, 3, figsize=(10, 4), sharex=True, sharey=True)
    for ax, (label, pos) in zip(axes, (("reference", item.ref[frame]),
                                       ("input", item.x[frame]),
                                       (best, item.outputs[best][frame]))):
        for c, p in skeleton.bones():
            ax.plot(pos[[c, p], 0], pos[[c, p], 1], "-o", ms=2, lw=1.5)
        ax.set_title(label)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
    axes[0].set_ylabel("y (mm, up)")
    save(fig, "skeletons.png")


def report_from_build(version_dir: Path, stage: str, log=print) -> Path | None:
    """Write ``evaluation/`` of a build whose final stage is an evaluate stage."""
    from .dataset import open_dataset
    from .stages.evaluate import scored_from_shards

    ds = open_dataset(version_dir, stage=stage)
    seqs = list(ds)
    if not seqs:
        return None
    items = scored_from_shards(seqs)
    skeleton = Skeleton(ds.name, seqs[0].joint_names, seqs[0].parents)
    skipped = {}
    for s in seqs:
        skipped.update(s.attrs.get("metrics", {}).get("skipped", {}))
    results = score(items, skeleton)
    out = write_report(Path(version_dir) / "evaluation", items, results,
                       title=f"{ds.name} {ds.version}", skipped=skipped, skeleton=skeleton,
                       condition=condition_of(ds.name, seqs[0].attrs))
    log(f"evaluation report: {out / 'report.md'}")
    return out


def cross_subject_brace(ds, *, seed: int = 0, log=print) -> dict:
    """Per subject, a BRACE model trained on every *other* subject's D-Mocap → mocap pairs."""
    from .enhance import ours

    seqs = list(ds)
    subjects = sorted({s.subject for s in seqs if s.subject is not None})
    if len(subjects) < 2:
        return {}
    models = {}
    for test in subjects:
        pairs = [(s.positions.astype(np.float64), s.reference_positions.astype(np.float64),
                  s.mask & s.reference_mask) for s in seqs if s.subject != test]
        train = next(s for s in seqs if s.subject != test)
        log(f"training BRACE for subject {test} on {len(pairs)} sequences of the others")
        models[test] = ours.train_brace(pairs, fps=train.fps, seed=seed,
                                        camera_centre_mm=camera_centre_of(train))
    return models


def evaluate_dataset(path, *, stage=None, methods=DEFAULT_METHODS, models=None,
                     out_dir=None, params=None, cross_subject=False, log=print) -> dict:
    """Run ``methods`` on every sequence of the dataset at ``path`` and write the report.

    With ``cross_subject``, BRACE is trained per subject on the other subjects' pairs (the
    model never sees the subject it is evaluated on).
    """
    from .dataset import open_dataset

    ds = open_dataset(path, stage=stage)
    fold_models = {}
    if cross_subject and "brace" in methods:
        fold_models = {s: {**(models or {}), "brace": m}
                       for s, m in cross_subject_brace(ds, log=log).items()}
    items, skipped = [], {}
    skeleton = None
    attrs = {}
    for seq in ds:
        if seq.reference is None:
            from .errors import ShardError

            raise ShardError(f"sequence {seq.id} has no reference field to evaluate against",
                             path=path, fix="evaluate a stage that pairs data with a reference "
                             "(debias, simulate, or an imported release)")
        skeleton = skeleton or Skeleton(f"{ds.name}:{seq.n_joints}", seq.joint_names, seq.parents)
        attrs = attrs or seq.attrs
        ctx = EvalContext(fps=seq.fps, skeleton=skeleton, models=fold_models.get(
            seq.subject, models or {}), camera_centre_mm=camera_centre_of(seq),
            params=filter_params_for(seq.attrs, params))
        outputs, seconds, skip = run_methods(seq.positions, seq.mask, ctx, methods)
        skipped.update(skip)
        items.append(Scored(seq.id, seq.fps, seq.positions.astype(np.float64), seq.mask,
                            seq.reference_positions.astype(np.float64), seq.reference_mask,
                            outputs, seconds))
    results = score(items, skeleton)
    condition = condition_of(ds.name, attrs)
    out_dir = Path(out_dir or Path(ds.root) / "evaluation")
    write_report(out_dir, items, results, title=f"{ds.name} {ds.version} ({ds.stage})",
                 condition=condition, skipped=skipped, skeleton=skeleton)
    log(f"evaluation of {len(items)} sequences written to {out_dir}")
    return {"results": results, "skipped": skipped, "out_dir": out_dir, "condition": condition}
