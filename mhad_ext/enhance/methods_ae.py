"""Registers the autoencoder methods of the paper in :data:`mhad_ext.evaluation.METHODS`:
``ae`` (the autoencoder alone), ``kf-a`` and ``tkf-a`` (latent-space optimisation toward the KF
or Tobit KF output), ``tkf-a-bones`` (TKF-A with the paper's optional bone-length term) and
``tkf-r`` (the autoencoder, then the TKF). They need a trained model
(``mhad_ext train-ae``); importing this module needs PyTorch (``mhad-ext[enhance]``)."""
from __future__ import annotations

from ..evaluation import EvalContext, Method, register_method
from . import kalman, latent


def _filter_kw(ctx: EvalContext) -> dict:
    return {"fps": ctx.fps, "q": ctx.params.get("q", kalman.DEFAULT_Q_MM2_S3),
            "r": ctx.params.get("r", kalman.DEFAULT_R_MM2)}


BONE_WEIGHT = 1.0
"""Weight of the bone-length term of ``tkf-a-bones`` [mm² per mm²]; the lengths are the
library's default, the training skeleton's median bone lengths scaled to the subject's hip
height (:func:`~.latent.assisted`). Chosen on the published front D-Mocap of S02 with a model
trained on CMU + S02 (:mod:`~.latent`), never on S01."""


register_method(Method("ae", lambda x, m, ctx: latent.ae_only(x, m, ctx.models["ae"]),
                       needs=("ae",), description="Holden's convolutional autoencoder alone"))
register_method(Method("kf-a", lambda x, m, ctx: latent.kf_a(x, m, ctx.models["ae"],
                                                            **_filter_kw(ctx)),
                       needs=("ae",), description="KF-assisted autoencoder (latent optimisation)"))
register_method(Method("tkf-a", lambda x, m, ctx: latent.tkf_a(x, m, ctx.models["ae"],
                                                              **_filter_kw(ctx)),
                       needs=("ae",), description="TKF-assisted autoencoder (the paper's method)"))
register_method(Method("tkf-a-bones", lambda x, m, ctx: latent.tkf_a(
    x, m, ctx.models["ae"], bone_weight=BONE_WEIGHT, **_filter_kw(ctx)), needs=("ae",),
    description="TKF-A with the paper's optional bone-length term (weight 1, the training "
                "skeleton's bone lengths scaled to the subject's hip height)"))
register_method(Method("tkf-r", lambda x, m, ctx: latent.tkf_r(x, m, ctx.models["ae"],
                                                              **_filter_kw(ctx)),
                       needs=("ae",), description="autoencoder, then TKF (for drop-out)"))
