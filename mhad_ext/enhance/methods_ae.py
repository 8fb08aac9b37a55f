"""Registers the autoencoder methods of the paper in :data:`mhad_ext.evaluation.METHODS`:
``ae`` (the autoencoder alone), ``kf-a`` and ``tkf-a`` (latent-space optimisation toward the KF
or Tobit KF output), ``tkf-a-bones`` (TKF-A with the paper's optional bone-length term) and
``tkf-r`` (the autoencoder, then the TKF), and ``tkf-r-keep`` (TKF-R that keeps the measured
samples, a variant that is not the paper's). They need a trained model
(``mhad_ext train-ae``); importing this module needs PyTorch (``mhad-ext[enhance]``)."""
from __future__ import annotations

from ..evaluation import EvalContext, Method, filter_kw, register_method
from . import latent

BONE_WEIGHT = 1.0
"""Weight of the bone-length term of ``tkf-a-bones`` [mm² per mm²]; the lengths are the
library's default, the training skeleton's median bone lengths scaled to the subject's hip
height (:func:`~.latent.assisted`). Chosen on the published front D-Mocap of S02 with a model
trained on CMU + S02 (:mod:`~.latent`), never on S01."""


def ae_method(fn, tobit: bool | None = None, **fixed):
    """A METHODS entry: ``fn(x, mask, model, **filter keywords, **fixed)`` on the data's joints
    (the model's skeleton, or its phantom layout with the phantom passed through), with the
    same filter parameters as the ``kf`` / ``tkf`` methods (``tobit`` None: no filter)."""
    def run(x, mask, ctx: EvalContext):
        kw = {} if tobit is None else filter_kw(ctx, tobit)
        return latent.on_data_joints(fn, x, mask, ctx.models["ae"], ctx.skeleton.joint_names,
                                     **kw, **fixed)
    return run


register_method(Method("ae", ae_method(latent.ae_only), needs=("ae",),
                       description="Holden's convolutional autoencoder alone"))
register_method(Method("kf-a", ae_method(latent.kf_a, tobit=False), needs=("ae",),
                       description="KF-assisted autoencoder (latent optimisation)"))
register_method(Method("tkf-a", ae_method(latent.tkf_a, tobit=True), needs=("ae",),
                       description="TKF-assisted autoencoder (the paper's method)"))
register_method(Method("tkf-a-bones", ae_method(latent.tkf_a, tobit=True,
                                                 bone_weight=BONE_WEIGHT), needs=("ae",),
                       description="TKF-A with the paper's optional bone-length term (weight 1, "
                                   "the training skeleton's bone lengths scaled to the "
                                   "subject's hip height)"))
register_method(Method("tkf-r", ae_method(latent.tkf_r, tobit=True), needs=("ae",),
                       description="autoencoder, then TKF (for drop-out)"))
register_method(Method("tkf-r-keep", ae_method(latent.tkf_r, tobit=True, keep_observed=True),
                       needs=("ae",), description="TKF-R with the measured samples kept and the "
                       "autoencoder's reconstruction only in the gaps (not in the paper)"))
