"""Scoring: every method's output against the reference, pooled over sequences.

Every metric uses only samples where both the method's output and the reference are valid;
sequences are concatenated with a NaN frame between them, so per-frame metrics pool all frames
and speeds never span two sequences. :func:`scored_stage` is the one way a build's evaluate
shards are scored (the report and the dataset card both use it).
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from ..algorithms import metrics
from ..algorithms.camera import camera_centre_of  # noqa: F401  (the evaluation's, named here too)
from ..core.skeletons import Skeleton, derived_joints, measured_root
from ..methods.registry import needs_of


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


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity, where the system tells it)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def filter_params_for(attrs: dict, params: dict | None = None) -> dict:
    """Filter parameters for a sequence: the known measurement noise of a simulated corruption
    (r = σ², the model knowledge a filter designer has) unless ``params`` set r explicitly."""
    out = dict(params or {})
    sigma = (attrs.get("corruption") or {}).get("sigma_mm")
    if sigma and "r" not in out:
        out["r"] = float(sigma) ** 2
    return out


def concat_sequences(arrays: list[np.ndarray]) -> np.ndarray:
    """Sequences (T_i, ...) joined along time with one NaN (or False) frame between them, so
    pooled metrics take every frame and per-frame speeds never span two sequences."""
    pad = np.full((1,) + arrays[0].shape[1:], np.nan if arrays[0].dtype.kind == "f" else False,
                  dtype=arrays[0].dtype)
    return np.concatenate([a for arr in arrays for a in (arr, pad)][:-1])


def drop_partial(items: list[Scored], skipped: dict) -> None:
    """Remove, in place, the outputs of methods that ran on only some of ``items`` (a pooled
    score over a different set of sequences would not compare), and say so in ``skipped``."""
    names = {n for i in items for n in i.outputs}
    for name in sorted(names):
        ran = sum(name in i.outputs for i in items)
        if ran < len(items):
            why = skipped.get(name, "")
            _unscore(items, name, skipped, f"ran on {ran} of {len(items)} sequences, so it is "
                     "not scored" + (f"; on the others: {why}" if why else ""))


def _unscore(items: list[Scored], name: str, skipped: dict, why: str) -> None:
    """Take method ``name`` out of every item and record ``why`` in ``skipped``."""
    skipped[name] = why
    for i in items:
        i.outputs.pop(name, None)
        i.seconds.pop(name, None)


def drop_mixed_models(items: list[Scored], models_sha256: list[dict], skipped: dict) -> None:
    """Remove, in place, the outputs of model-based methods whose sequences were enhanced with
    different model files (``models_sha256``: per item, {kind: sha256} as the evaluate stage
    records it; e.g. a model retrained and a build rerun with ``--only``), and say so in
    ``skipped``: one row must mean one model."""
    for kind in sorted({k for m in models_sha256 for k in m}):
        shas = {m.get(kind) for m in models_sha256}
        if len(shas) < 2:
            continue
        for name in sorted({n for i in items for n in i.outputs}):
            if kind in needs_of(name):
                _unscore(items, name, skipped, f"the sequences were enhanced with {len(shas)} "
                         f"different {kind} models (or some without one); rebuild every "
                         "sequence with one model (--force) to score it")


def root_relative(positions_mm: np.ndarray, root: int) -> np.ndarray:
    """(T, J, 3) positions minus their own root joint ``root`` in every frame (NaN where the
    root is missing): the frame of the paper's autoencoder, which "learns the local body motion
    but not translational motion"."""
    x = np.asarray(positions_mm, dtype=np.float64)
    return x - x[:, root:root + 1]


def score(items: list[Scored], skeleton: Skeleton, threads: int | None = None) -> dict:
    """Pooled metrics per method over all ``items`` (see the module docstring); a method must
    have run on every item (:func:`drop_partial`).

    The methods are scored in ``threads`` threads (default: one per core), each method by
    itself with the same arithmetic, so the figures do not depend on the count; numpy's array
    operations run outside Python's lock, so a full evaluation's 17 methods score in about
    half the time on 2 cores (the scoring is the part of ``evaluate`` after the workers).

    Derived joints (:data:`~mhad_ext.core.skeletons.DERIVED_JOINTS`, the phantom of the CMU
    layouts) are never scored: their reference mask is False, so they are missing from every
    mean, per-joint value (NaN) and coverage. Besides the world-frame errors (``mpjpe_mm``,
    ``rmse_coord_mm``), ``mpjpe_rootrel_mm`` and ``rmse_coord_rootrel_mm`` score every joint
    relative to its own root (:func:`root_relative`, the estimate's and the reference's alike;
    the root itself, 0 by construction, is left out). ``bone_error_mm`` is the bone length
    error per frame, ``bone_error_mean_mm`` the error of the mean length
    (:func:`~mhad_ext.algorithms.metrics.bone_length_error_mm`). ``quadrants`` holds the eight body
    regions of the paper's Table 6 (:data:`~mhad_ext.algorithms.metrics.BODY_REGIONS`); each also carries
    the input's speed against the reference's (``input_*``: its D-Mocap and mocap columns).
    """
    names = [n for n in items[0].outputs]
    missing = [n for n in names if any(n not in i.outputs for i in items)]
    if missing or any(set(i.outputs) - set(names) for i in items):
        raise ValueError(f"score: methods {missing or 'beyond the first item'} did not run on "
                         "every sequence; call drop_partial first.")
    measured = ~derived_joints(skeleton.joint_names)
    ref = concat_sequences([i.ref for i in items])
    ref_mask = concat_sequences([i.ref_mask for i in items]) & measured
    root = measured_root(skeleton.joint_names, skeleton.parents)
    ref_rel = root_relative(ref, root)
    rel_mask = ref_mask.copy()
    rel_mask[:, root] = False
    frames = sum(len(i.x) for i in items)
    fps = float(np.median([i.fps for i in items]))
    has_angles = all(j in skeleton.joint_names for j in ("MidHip", "LHip", "RHip", "LKnee",
                                                         "RKnee", "LAnkle", "RAnkle", "Neck"))
    has_quadrants = all(j in skeleton.joint_names for q in metrics.QUADRANTS.values() for j in q)
    if has_quadrants:
        x = concat_sequences([i.x for i in items])
        x_mask = concat_sequences([np.asarray(i.mask, bool) for i in items])
        inputs = metrics.quadrant_analysis(x, ref, fps, skeleton, mask_est=x_mask,
                                           mask_ref=ref_mask)
    def one(name):
        est = concat_sequences([i.outputs[name] for i in items])
        valid = metrics.valid_pairs(est, ref, mask_ref=ref_mask)
        est_rel = root_relative(est, root)
        r = {"mpjpe_mm": metrics.mpjpe_mm(est, ref, mask_ref=ref_mask),
             "rmse_coord_mm": metrics.rmse_per_coordinate_mm(est, ref, mask_ref=ref_mask),
             "mpjpe_rootrel_mm": metrics.mpjpe_mm(est_rel, ref_rel, mask_ref=rel_mask),
             "rmse_coord_rootrel_mm": metrics.rmse_per_coordinate_mm(est_rel, ref_rel,
                                                                     mask_ref=rel_mask),
             "per_joint_mpjpe_mm": metrics.mpjpe_mm(est, ref, mask_ref=ref_mask,
                                                    per_joint=True).tolist(),
             "bone_error_mm": metrics.bone_length_error_mm(est, ref, skeleton, mask_ref=ref_mask),
             "bone_error_mean_mm": metrics.bone_length_error_mm(est, ref, skeleton,
                                                                mask_ref=ref_mask, mode="mean"),
             "gross_fraction": float(np.mean(metrics.norm_mm(est - ref)[valid] > 200.0)),
             "coverage": float(valid.sum() / max(ref_mask.sum(), 1))}
        if has_angles:
            r["angle_error_deg"] = metrics.angle_error_deg(est, ref, skeleton, mask_ref=ref_mask)
        if has_quadrants:
            r["quadrants"] = metrics.quadrant_analysis(est, ref, fps, skeleton, mask_ref=ref_mask)
            for q, v in r["quadrants"].items():
                v.update({"input_speed_mm_s": inputs[q]["est_speed_mm_s"],
                          "input_ref_speed_mm_s": inputs[q]["ref_speed_mm_s"],
                          "input_speed_diff_pct": inputs[q]["speed_diff_pct"]})
        secs = sum(i.seconds.get(name, 0.0) for i in items)
        r["ms_per_frame"] = 1000.0 * secs / max(frames, 1)
        return r

    threads = min(len(names), threads or usable_cores())
    if threads <= 1:
        return {name: one(name) for name in names}
    with ThreadPoolExecutor(threads) as pool:
        return dict(zip(names, pool.map(one, names)))


PAPER_PROTOCOL = " (paper protocol)"
"""Suffix of the rows of :func:`add_paper_protocol`."""


def add_paper_protocol(items: list[Scored], names=None) -> list[str]:
    """Add, in place, the paper's protocol rows: per sequence and method (``names``, default
    every output but ``raw``), the output with its per-joint mean offset to the reference
    removed (the paper's bias removal, its eq. 24, applied after inverse scaling to the
    enhanced output: :func:`~mhad_ext.algorithms.geometry.joint_bias_mm` over the frames valid in both,
    then :func:`~mhad_ext.algorithms.geometry.remove_bias`), as method ``<name> (paper protocol)``. These
    rows use the reference, so they are an optimistic protocol, not a method: errors on the
    same frames afterwards cannot be matched by data without mocap. Returns the new names."""
    from ..algorithms.geometry import joint_bias_mm, remove_bias

    added = []
    for item in items:
        for name in [n for n in (names or list(item.outputs)) if n != "raw"
                     and not n.endswith(PAPER_PROTOCOL)]:
            out = item.outputs[name]
            valid = (np.isfinite(out).all(-1) & np.isfinite(item.ref).all(-1)
                     & np.asarray(item.ref_mask, bool))
            debiased, _ = remove_bias(out, joint_bias_mm(out, item.ref, valid))
            item.outputs[name + PAPER_PROTOCOL] = np.asarray(debiased, dtype=np.float64)
            if name in item.seconds:
                item.seconds[name + PAPER_PROTOCOL] = item.seconds[name]
            if name + PAPER_PROTOCOL not in added:
                added.append(name + PAPER_PROTOCOL)
    return added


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


def method_times(items: list[Scored]) -> dict[str, dict]:
    """Per method, the time it took: ``{"sequences", "frames", "seconds", "ms_per_frame"}``
    over the items it ran on (``Scored.seconds``), in the order the methods first appear."""
    out: dict[str, dict] = {}
    for i in items:
        for name in [n for n in i.outputs if n in i.seconds] + [
                n for n in i.seconds if n not in i.outputs]:
            t = out.setdefault(name, {"sequences": 0, "frames": 0, "seconds": 0.0})
            t["sequences"] += 1
            t["frames"] += len(i.x)
            t["seconds"] += float(i.seconds[name])
    for t in out.values():
        t["ms_per_frame"] = 1000.0 * t["seconds"] / max(t["frames"], 1)
    return out


PREFIX = "enh_"
"""An evaluate shard stores method NAME's output as the position field ``enh_NAME`` (mm)."""


def scored_from_shards(sequences) -> list[Scored]:
    """Evaluation items rebuilt from evaluate-stage sequences (their ``enh_*`` fields)."""
    items = []
    for seq in sequences:
        outputs = {f[len(PREFIX):]: seq.arrays[f].astype(np.float64)
                   for f in seq.position_fields if f.startswith(PREFIX)}
        items.append(Scored(seq.id, seq.fps, seq.positions.astype(np.float64), seq.mask,
                            seq.reference_positions.astype(np.float64), seq.reference_mask,
                            outputs, seq.attrs.get("metrics", {}).get("seconds", {})))
    return items


@dataclass
class StageScores:
    """A build's evaluate stage, scored: the items, per-method results, why methods are
    missing, the time per method as recorded when the shards were computed, and the dataset."""

    items: list[Scored]
    results: dict
    skipped: dict
    times: dict
    skeleton: Skeleton
    sequences: list
    dataset: object


def scored_stage(version_dir, stage: str) -> StageScores | None:
    """Score the ``enh_*`` fields of a build's evaluate ``stage`` (None if it has no sequence):
    the one scoring path of the build's report and the dataset card. Methods that ran on only
    some sequences, or with different models, are listed in ``skipped`` instead of scored."""
    from ..shards.dataset import open_dataset

    ds = open_dataset(version_dir, stage=stage)
    seqs = list(ds)
    if not seqs:
        return None
    items = scored_from_shards(seqs)
    skeleton = Skeleton(ds.name, seqs[0].joint_names, seqs[0].parents)
    skipped = {}
    for s in seqs:
        skipped.update(s.attrs.get("metrics", {}).get("skipped", {}))
    times = method_times(items)
    drop_mixed_models(items, [s.attrs.get("metrics", {}).get("models_sha256", {}) for s in seqs],
                      skipped)
    drop_partial(items, skipped)
    results = score(items, skeleton) if items and items[0].outputs else {}
    return StageScores(items, results, skipped, times, skeleton, seqs, ds)
