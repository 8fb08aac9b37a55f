"""Registers our own enhancer, BRACE (:mod:`mhad_ext.enhance.ours`), in
:data:`mhad_ext.evaluation.METHODS`: ``brace-nomodel`` (bone-length gating, re-estimation along
the camera ray, masked smoothing; needs no training) and ``brace`` (plus the denoiser trained
on D-Mocap → mocap pairs of other subjects; needs a model)."""
from __future__ import annotations

from ..evaluation import EvalContext, Method, register_method
from . import ours


def _run(with_model: bool):
    def run(x, mask, ctx: EvalContext):
        model = ctx.models["brace"] if with_model else None
        centre = ctx.camera_centre_mm
        if centre is None and model is None:
            raise ValueError("no camera centre is known for this data's frame, and BRACE needs "
                             "the camera rays")
        return ours.enhance_brace(x, mask, fps=ctx.fps, model=model,
                                  camera_centre_mm=centre if centre is not None else None)
    return run


register_method(Method(ours.METHOD_NOMODEL, _run(False),
                       description="ours: bone-length gating + ray re-estimation + masked RTS"))
register_method(Method(ours.METHOD, _run(True), needs=("brace",),
                       description="ours: BRACE with its denoiser trained on other subjects"))
