"""Per-joint bias removal after registration (FORMATS.md §5).

Kinect skeletons place joints systematically off the mocap joint centres (a depth camera sees
the body surface, not the joint; OpenPose's hip is not the mocap hip). The paper estimates one
constant offset per joint, the mean over frames of (D-Mocap − Mocap), and subtracts it.

Note for evaluation: the offsets are computed from the reference itself, so errors measured on
the same frames after debiasing are optimistic; estimate them on other sequences (e.g. the
subject's other takes) when that matters.
"""
from __future__ import annotations

import numpy as np

from mhad_ext.errors import StageError
from mhad_ext.stages.register import paired_points


def joint_bias_mm(dmocap_mm, reference_mm, mask=None):
    """Mean offset (D-Mocap − reference) per joint over the frames where both are valid.

    Parameters
    ----------
    dmocap_mm, reference_mm : array (T, J, 3)
        Registered, frame-synchronised skeletons in mm. NaN = missing.
    mask : bool array (T, J), optional
        False excludes a point from the mean.

    Returns
    -------
    offsets_mm : (J, 3) float64
        NaN for a joint that has no frame valid in both (and in ``mask``): its bias is unknown,
        and :func:`remove_bias` leaves such a joint unchanged.
    """
    src, tgt, valid = paired_points(dmocap_mm, reference_mm, mask, who="joint_bias_mm")
    difference = np.where(valid[..., None], src - tgt, 0.0)
    n_frames = valid.sum(axis=0)  # (J,)
    offsets = np.full((src.shape[1], 3), np.nan)
    has = n_frames > 0
    offsets[has] = difference.sum(axis=0)[has] / n_frames[has, None]
    return offsets


def remove_bias(dmocap_mm, offsets_mm):
    """Subtract each joint's offset from every frame of it.

    A joint whose offset is not finite (no frame to estimate it from) is left unchanged rather
    than made NaN or shifted by a guess, and is reported in ``corrected`` so the caller can record
    it; missing data (NaN) stay NaN.

    Parameters
    ----------
    dmocap_mm : array (T, J, 3) in mm.
    offsets_mm : array (J, 3) in mm, e.g. from :func:`joint_bias_mm`.

    Returns
    -------
    debiased_mm : (T, J, 3) in dmocap's float dtype.
    corrected : bool (J,)
        True where the joint's offset was subtracted, False where the joint was left unchanged.
    """
    data = np.asarray(dmocap_mm)
    offsets = np.asarray(offsets_mm, dtype=np.float64)
    if data.ndim != 3 or data.shape[2] != 3 or offsets.shape != data.shape[1:]:
        raise StageError(f"remove_bias: expected D-Mocap (T, J, 3) and offsets (J, 3) with the "
                         f"same J; got {data.shape} and {offsets.shape}.",
                         fix="estimate the offsets with joint_bias_mm on the same skeleton.")
    dtype = data.dtype if np.issubdtype(data.dtype, np.floating) else np.dtype(np.float64)
    corrected = np.isfinite(offsets).all(axis=1)
    applied = np.where(corrected[:, None], offsets, 0.0)
    return (data - applied).astype(dtype, copy=False), corrected


# ---------------------------------------------------------------------------------------------
# Stage declaration (added by the pipeline engine's owner).
# ---------------------------------------------------------------------------------------------
from mhad_ext.pipeline.stage import StageContext, StageSpec, register_stage  # noqa: E402
from mhad_ext.skeletons import MHAD16  # noqa: E402

GROSS_ERROR_MM = 200.0


def joint_errors_mm(positions_mm, reference_mm, mask, reference_mask) -> np.ndarray:
    """(T, J) Euclidean distance in mm, NaN where either sample is missing."""
    err = np.linalg.norm(positions_mm.astype(np.float64) - reference_mm, axis=-1)
    return np.where(mask & reference_mask, err, np.nan)


def _stage(ctx: StageContext):
    """Subtract each joint's mean offset to the reference; store ``bias_offsets_mm``."""
    seq = ctx.inputs["register"]
    valid = seq.mask & seq.reference_mask
    offsets = joint_bias_mm(seq.positions, seq.reference_positions, valid)
    debiased, corrected = remove_bias(seq.positions, offsets)
    before = joint_errors_mm(seq.positions, seq.reference_positions, seq.mask, seq.reference_mask)
    seq.arrays.update({"positions": debiased.astype(np.float32), "bias_offsets_mm": offsets,
                       "bias_corrected": corrected})
    seq.array_units.update({"bias_offsets_mm": "mm (NaN: joint never valid, left unchanged)",
                            "bias_corrected": "bool"})
    err = joint_errors_mm(seq.positions, seq.reference_positions, seq.mask, seq.reference_mask)
    seq.attrs["metrics"] = {
        "sum_mm_per_joint": np.nansum(err, axis=0).tolist(),
        "n_per_joint": np.isfinite(err).sum(axis=0).tolist(),
        "gross": int((err > GROSS_ERROR_MM).sum()),
        "sum_before_mm": float(np.nansum(before)), "n_before": int(np.isfinite(before).sum()),
        "joints_not_corrected": [seq.joint_names[j] for j in np.flatnonzero(~corrected)]}
    return seq


def _summarize(metrics):
    if not metrics:
        return []
    s = np.sum([m["sum_mm_per_joint"] for m in metrics.values()], axis=0)
    n = np.sum([m["n_per_joint"] for m in metrics.values()], axis=0)
    gross = sum(m["gross"] for m in metrics.values())
    before = sum(m["sum_before_mm"] for m in metrics.values()) / max(
        sum(m["n_before"] for m in metrics.values()), 1)
    per_joint = s / np.maximum(n, 1)
    return [f"final D-Mocap against mocap: mean joint error {s.sum() / max(n.sum(), 1):.1f} mm "
            f"(before bias removal {before:.1f} mm), {100 * gross / max(n.sum(), 1):.1f} % of "
            f"joints > {GROSS_ERROR_MM:.0f} mm",
            "  per joint (mm): " + ", ".join(f"{j} {e:.0f}" for j, e in
                                              zip(MHAD16.joint_names, per_joint))]


register_stage(StageSpec("debias", "1", {}, _stage, inputs=("register",), summarize=_summarize,
                         description="subtract the per-joint mean offset to the mocap reference"))
