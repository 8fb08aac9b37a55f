"""report.md and report.json: tables shaped like the paper's, beside its numbers."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ..algorithms import metrics
from ..core.skeletons import DERIVED_JOINTS, Skeleton
from ..methods.registry import METHODS
from .figures import write_figures
from .paper import (
    METRIC_NAMES,
    METRIC_WHY,
    PAPER_METRIC,
    PAPER_TABLE2_CM,
    PAPER_TABLE3_MHAD_CM,
    PAPER_TKF_A_MS_PER_FRAME,
    cm,
    paper_order,
    paper_rows,
    table1_lines,
    table6_lines,
)
from .score import PAPER_PROTOCOL, Scored, condition_of, scored_stage, usable_cores


def _cpu_note() -> str:
    cores = usable_cores()
    torch = sys.modules.get("torch")
    threads = f", {torch.get_num_threads()} PyTorch thread(s)" if torch is not None else ""
    return f"{cores} CPU core(s){threads}"




def _mm(v_mm) -> str:
    return "–" if v_mm is None or not np.isfinite(v_mm) else f"{v_mm:.1f}"


def rows_lines(results: dict, skipped: dict) -> list[str]:
    """What each row of the tables tests: the registry's description of every method (and of
    the paper-protocol rows)."""
    names = [m for m in dict.fromkeys(list(results) + list(skipped))
             if m != "raw" and not m.endswith(PAPER_PROTOCOL)]
    if not names:
        return []
    lines = ["## What each row tests", ""]
    for m in names:
        about = METHODS[m].description if m in METHODS else "a user's own method"
        if m in METHODS and not METHODS[m].in_paper and "not in the paper" not in about:
            about += " (not in the paper)"
        lines.append(f"- `{m}`: {about}.")
    if any(m.endswith(PAPER_PROTOCOL) for m in results):
        lines.append(f"- `<method>{PAPER_PROTOCOL}` (Tables 2 and 3 only): that method's output "
                     "with the paper's bias removal after recovery, which uses the reference "
                     "(its eq. 24: an optimistic protocol, not a method).")
    return lines + [""]


def format_method_times(times: dict, title: str = "time per method") -> list[str]:
    """Plain-text lines of :func:`method_times` (for the console and logs)."""
    if not times:
        return [f"{title}: no method ran"]
    lines = [f"{title}:",
             f"  {'method':<14} {'sequences':>9} {'frames':>10} {'seconds':>9} {'ms/frame':>9}"]
    for m, t in times.items():
        lines.append(f"  {m:<14} {t['sequences']:>9} {t['frames']:>10,} {t['seconds']:>9.2f} "
                     f"{t['ms_per_frame']:>9.3f}")
    total = sum(t["seconds"] for t in times.values())
    lines.append(f"  {'all methods':<14} {'':>9} {'':>10} {total:>9.2f}")
    return lines


def input_record_of(root) -> dict:
    """What the dataset's raw input was, as its build recorded it in ``manifest.json`` (the
    ``input`` entry: ``{"kind": "synthetic", "generator_version", "params", ...}`` for the
    embedded synthetic MHAD tree), looked for at ``root`` and its parent (a stage folder);
    {} when there is no readable manifest or it records nothing."""
    from ..shards.manifest import MANIFEST_NAME

    if root is None:
        return {}
    for folder in (Path(root), Path(root).parent):
        path = folder / MANIFEST_NAME
        if path.is_file():
            try:
                return dict(json.loads(path.read_text()).get("input") or {})
            except (OSError, ValueError, AttributeError, TypeError):
                return {}
    return {}


def input_notes(input_record: dict, attrs: dict) -> list[str]:
    """Markdown paragraphs a reader must see first about the input: that it is synthetic, or
    that it is the authors' rear set (:data:`~mhad_ext.io.published.REAR_SET_NOTE`)."""
    lines = []
    if input_record.get("kind") == "synthetic":
        lines += ["**The input of this dataset is synthetic**: simulated data in the MHAD layout "
                  "(mhad_ext's synthetic tree, generator version "
                  f"{input_record.get('generator_version', '?')}; see its `SYNTHETIC.md`), not "
                  "Berkeley MHAD. The errors below describe the simulation, so they are not "
                  "compared with the paper's: the paper's figures are printed for reference "
                  "only, without a difference.", ""]
    from ..io.published import REAR_SET_NOTE, is_published_front, is_published_rear

    if is_published_rear(attrs):
        lines += [f"**The authors' rear set.** {REAR_SET_NOTE}", ""]
    if is_published_front(attrs):
        lines += [CHOSEN_ON_RELEASE_NOTE, ""]
    note = reference_use_note(attrs)
    if note:
        lines += [note, ""]
    return lines


def reference_use_note(attrs: dict) -> str | None:
    """That the input was registered and debiased with the same sequence's mocap, the reference
    every figure is scored against, when ``attrs`` (a sequence's) say so: the authors' front
    set, or a build whose chain has ``debias`` (after ``register``); else None."""
    from ..io.published import is_published_front

    prov = attrs.get("_provenance") or {}
    chain = {prov.get("stage"), *(prov.get("inputs") or {})}
    if is_published_front(attrs):
        how = ("The authors' release was registered to the mocap and debiased (its eq. 24: "
               "each joint's mean offset to the mocap removed) per sequence, with the same "
               "sequence's mocap over the same frames")
    elif "debias" in chain:
        how = ("`register` fitted each sequence rigidly to its own mocap and `debias` removed "
               "each joint's mean offset to that mocap over the same frames")
    else:
        return None
    return (f"**Scored on input prepared with its own reference.** {how}. Every method here, "
            "and the input itself (`raw`), is scored on that input against that same mocap, "
            "so every figure is optimistic for data without mocap.")


CHOSEN_ON_RELEASE_NOTE = (
    "**Not held out for the library defaults.** This is the authors' published front set, and "
    "the methods' default parameters were chosen on its subjects S01 and S02: the filters' q, r "
    "and adaptive limits (`tkf_c`, the window) on S01 and S02 together (mhad_ext.methods."
    "kalman), the latent methods' Adam steps, step size and bone-length weight on S02 with a "
    "model trained on CMU + S02 (mhad_ext.methods.latent), and BRACE's settings on S02 "
    "(mhad_ext.methods.ours.BraceParams). On S01 and S02 every figure below is in-sample for "
    "those choices; `evaluate --cross-subject --tune-filters` chooses the filters' per fold "
    "on the training subjects instead.")
"""What a reader of an evaluation of the published front set must know first: which of its
sequences chose the defaults the methods ran with."""


def render_report(results: dict, *, title: str, condition: str | None, skipped: dict,
                  skeleton: Skeleton, n_sequences: int, n_frames: int, notes=(),
                  synthetic: bool = False, max_gap_s: float | None = None,
                  figures: dict | None = None) -> str:
    """report.md: tables shaped like the paper's Tables 1–6, ours beside the paper's.

    ``synthetic``: the input is simulated (:func:`input_notes` says so in ``notes``), so the
    paper's numbers are printed labelled as the paper's, with no gap and no order check.
    ``max_gap_s``: the input-gap limit of the outputs, stated beside the coverage column.
    ``figures``: what each figure shows (:func:`write_figures`)."""
    paper = PAPER_TABLE2_CM.get(condition or "", {})
    metric = PAPER_METRIC.get(condition or "", "mpjpe_mm")
    metric_name = METRIC_NAMES[metric]
    lines = [f"# Evaluation: {title}", ""]
    lines += list(notes) + ([""] if notes and notes[-1] != "" else [])
    derived = [n for n in skeleton.joint_names if n in DERIVED_JOINTS]
    lines += [f"{n_sequences} sequences, {n_frames:,} frames, {skeleton.n_joints} joints"
              + (f" ({', '.join(derived)} derived from the others, so never scored)"
                 if derived else "") + ". Errors are against the dataset's reference, over "
              "samples valid in both; MPJPE is the per-joint mean Euclidean error averaged over "
              "joints, RMSE is per coordinate; both in the world frame and root-relative (every "
              "joint minus its own root, the reference's and the estimate's alike; the root "
              "itself left out).", ""]
    if condition and synthetic:
        lines += [f"The paper's figures shown are those of its condition **{condition}** (Lannan "
                  "et al. 2022, Table 2), measured on real data: not comparable with this "
                  "synthetic input.", ""]
    elif condition:
        lines += [f"Paper condition: **{condition}** (Lannan et al. 2022, Table 2). Its "
                  f"figures are set beside our world-frame **{metric_name}**, the metric its "
                  "\"Corrupted Data\" column matches (" + METRIC_WHY[metric] + ").", ""]
    lines += rows_lines(results, skipped)
    protocol = {m: r for m, r in results.items() if m.endswith(PAPER_PROTOCOL)}
    methods = {m: r for m, r in results.items() if m not in protocol}
    if results:
        cols = list(methods)
        what = "the input (`raw`) and of every method" if "raw" in results else "every method"
        lines += [f"## Table 1: per-joint MPJPE (mm) of {what}", "",
                  "| joint | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
        for j, name in enumerate(skeleton.joint_names):
            lines.append(f"| {name} | " + " | ".join(
                _mm(results[m]["per_joint_mpjpe_mm"][j]) for m in cols) + " |")
        lines.append("")
    if condition == "mhad":
        lines += table1_lines(results, skeleton.joint_names, comparable=not synthetic)
    head = ("| method | MPJPE | RMSE per coordinate | MPJPE root-relative | RMSE root-relative | ")
    if synthetic:
        lines += ["## Table 2: joint position error (cm)", "",
                  head + f"the paper's {metric_name} (real data) | > 200 mm | coverage |",
                  "|---|---|---|---|---|---|---|---|"]
    else:
        lines += ["## Table 2: joint position error (cm)", "",
                  head + f"paper | gap ({metric_name} − paper) | > 200 mm | coverage |",
                  "|---|---|---|---|---|---|---|---|---|"]
    beside = paper_rows(condition, results)           # our row → (paper column, figure)
    moved = {col: m for m, (col, _) in beside.items() if m != col}
    for m, r in results.items():
        p = beside[m][1] if m in beside else None
        shown = f"→ {moved[m]}" if m in moved else ("–" if p is None else p)
        cells = [m, cm(r["mpjpe_mm"]), cm(r["rmse_coord_mm"]), cm(r.get("mpjpe_rootrel_mm")),
                 cm(r.get("rmse_coord_rootrel_mm")), shown]
        if not synthetic:
            cells.append("–" if p is None else f"{r[metric] / 10 - p:+.2f}")
        cells += [f"{100 * r['gross_fraction']:.1f} %", f"{100 * r['coverage']:.0f} %"]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    for m, why in skipped.items():
        lines.append(f"| {m} | skipped: {why} | | | | {paper.get(m, '–')} |"
                     + (" | |" if synthetic else " | | |"))
    if not synthetic:
        lines += paper_order(results, {m: v for m, (_, v) in beside.items()}, metric)
    if max_gap_s is None:
        limit = ""
    elif np.isinf(max_gap_s):
        limit = (" With max_gap_s = inf the methods bridge every gap of the input, however "
                 "long, and those bridges count.")
    else:
        limit = (f" A method's output is missing over every run of missing input longer than "
                 f"max_gap_s = {max_gap_s:g} s (invented, not measured), so it is not counted.")
    lines += ["", "Coverage: the share of the reference's valid samples where the method has an "
              "output." + limit, ""]
    lines += ["Which metric the paper's Table 2 uses, from its \"Corrupted Data\" column: for "
              "AWGN σ = 10 and 7 cm it prints 9.9 and 7.1 cm, the world-frame RMSE per "
              "coordinate of that noise (MPJPE would be about 1.6× larger, a root-relative RMSE "
              "√2× larger); for the MHAD D-Mocap 8.4 cm, close to an MPJPE (the per-coordinate "
              "RMSE of D-Mocap, whose gross outliers weigh in squared, is nearly twice its "
              "MPJPE); for drop-out it depends on a fill the paper does not describe.", ""]
    if not results:
        lines += ["No method produced an output (see the reasons above), so there are no "
                  "further tables.", ""]
    else:
        lines += ["## Table 3: bone length error (cm)", "",
                  "Two definitions: per frame, the mean over frames of |L_est(t) − L_ref(t)|; "
                  "and of the mean length, |mean L_est − mean L_ref| (fluctuations that average "
                  "out do not count). The paper does not say which it uses, and on the authors' "
                  "published front set (S01, S02) neither reproduces its D-Mocap figure (2.7 cm; "
                  "docs/results.md, \"Baseline fidelity\").", "",
                  "| method | per frame | of the mean length | paper (MHAD) |", "|---|---|---|---|"]
    for m, r in results.items():
        p = PAPER_TABLE3_MHAD_CM.get(m) if condition == "mhad" else None
        lines.append(f"| {m} | {cm(r['bone_error_mm'])} | {cm(r.get('bone_error_mean_mm'))} | "
                     f"{'–' if p is None else p} |")
    lines.append("")
    if all("angle_error_deg" in r for r in results.values()) and results:
        angles = list(metrics.ANGLES)
        lines += ["## Table 4: joint angle error (degrees)", "",
                  "| method | " + " | ".join(a.replace("_", " ") for a in angles) + " | mean |",
                  "|---|" + "---|" * (len(angles) + 1)]
        for m, r in methods.items():
            a = r["angle_error_deg"]
            lines.append(f"| {m} | " + " | ".join(f"{a[k]:.1f}" for k in angles)
                         + f" | {a['mean']:.1f} |")
        lines.append("")
        lines += _bone_angle_filter_lines(methods)
    if results:
        lines += ["## Table 5: runtime", "", f"Wall-clock time of this run on {_cpu_note()}; "
                  "the filters and the autoencoder share the machine with whatever else ran.",
                  "", "| method | sequences | frames | seconds | ms per frame |",
                  "|---|---|---|---|---|"]
        for m, r in methods.items():
            lines.append(f"| {m} | {n_sequences} | {n_frames:,} | "
                         f"{r['ms_per_frame'] * n_frames / 1000:.2f} | {r['ms_per_frame']:.3f} |")
        lines += [f"| tkf-a (paper, GTX 1080 + MATLAB) | | | | {PAPER_TKF_A_MS_PER_FRAME:g} |",
                  ""]
    if all("quadrants" in r for r in results.values()) and results:
        lines += table6_lines(methods, comparable=not synthetic)
    if figures:
        lines += ["Figures:", ""] + [f"- `figures/{name}`: {f['title']}"
                                     for name, f in figures.items()] + [""]
    return "\n".join(lines)


def _bone_angle_filter_lines(results: dict) -> list[str]:
    """What Table 4 says of the bone-angle EKF / UKF, from this run's figures: our own design
    (a chain of per-bone filters, each parent's estimate taken as exact, no child correcting
    its parent), and whether they worsen the mean joint-angle error against the input."""
    names = [m for m in ("ekf", "ukf") if m in results]
    if not names or "raw" not in results:
        return []
    raw = results["raw"]["angle_error_deg"]["mean"]
    worse = [m for m in names if results[m]["angle_error_deg"]["mean"] > raw]
    figures = " and ".join(f"`{m}` {results[m]['angle_error_deg']['mean']:.1f}°" for m in names)
    verdict = (f"{' and '.join(f'`{m}`' for m in worse)} "
               f"{'worsen' if len(worse) > 1 else 'worsens'} the joint-angle error"
               if worse else "neither worsens the joint-angle error")
    return [f"The bone-angle filters are our own design, not the paper's ref. [61]'s (which "
            f"gives no model): a chain of per-bone filters, each taking its parent's estimate "
            f"as exact, a child never correcting its parent. Here {verdict}: {figures} against "
            f"the input's {raw:.1f}° (mean of the six angles).", ""]


def write_report(out_dir: Path, items: list[Scored], results: dict, *, title: str,
                 condition: str | None, skipped: dict, skeleton: Skeleton, notes=(),
                 extra: dict | None = None, input_record: dict | None = None,
                 max_gap_s: float | None = None) -> Path:
    """Write report.md, report.json and figures/ into ``out_dir`` (atomically per file);
    ``extra``: further top-level entries of report.json (e.g. ``per_subject``);
    ``input_record``: the manifest's ``input`` entry (synthetic or not, :func:`input_record_of`);
    ``max_gap_s``: the input-gap limit the outputs were made with."""
    from ..core.atomic import write_text_atomic

    out_dir = Path(out_dir)
    input_record = dict(input_record or {})
    synthetic = input_record.get("kind") == "synthetic"
    n_frames = sum(len(i.x) for i in items)
    figures = write_figures(out_dir / "figures", items, results, skeleton)
    md = render_report(results, title=title, condition=condition, skipped=skipped,
                       skeleton=skeleton, n_sequences=len(items), n_frames=n_frames, notes=notes,
                       synthetic=synthetic, max_gap_s=max_gap_s, figures=figures)
    write_text_atomic(out_dir / "report.md", md)
    doc = {"title": title, "condition": condition, "n_sequences": len(items),
           "n_frames": n_frames, "joint_names": list(skeleton.joint_names),
           "input": input_record, "synthetic": synthetic,
           "max_gap_s": None if max_gap_s is None else (  # JSON has no inf
               "inf" if np.isinf(max_gap_s) else float(max_gap_s)),
           "methods": {m: {k: v for k, v in r.items() if k != "ms_per_frame"}
                       for m, r in results.items()},
           "runtime": {m: {"ms_per_frame": r["ms_per_frame"]} for m, r in results.items()},
           "skipped": skipped,
           "paper": {"table2_cm": PAPER_TABLE2_CM.get(condition or ""),
                     "table3_mhad_cm": PAPER_TABLE3_MHAD_CM if condition == "mhad" else None,
                     "comparable": not synthetic},
           "figures": figures,
           **(extra or {})}
    write_text_atomic(out_dir / "report.json", json.dumps(doc, indent=1, default=jsonable) + "\n")
    return out_dir


def jsonable(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, tuple):
        return list(v)
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def report_from_build(version_dir: Path, stage: str, log=print) -> Path | None:
    """Write ``evaluation/`` of a build whose final stage is an evaluate stage, and log the
    time each method took (as recorded in the shards when they were computed)."""
    sc = scored_stage(version_dir, stage)
    if sc is None:
        return None
    first = sc.sequences[0]
    input_record = input_record_of(version_dir)
    out = write_report(Path(version_dir) / "evaluation", sc.items, sc.results,
                       title=f"{sc.dataset.name} {sc.dataset.version}", skipped=sc.skipped,
                       skeleton=sc.skeleton, condition=condition_of(sc.dataset.name, first.attrs),
                       notes=input_notes(input_record, first.attrs), input_record=input_record,
                       max_gap_s=(first.params or {}).get("max_gap_s"))
    for line in format_method_times(sc.times, "time per method (as recorded when each shard "
                                              "was computed)"):
        log(line)
    log(f"evaluation report: {out / 'report.md'}")
    return out
