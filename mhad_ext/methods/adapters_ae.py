"""The functions behind the autoencoder methods of :data:`~.registry.METHODS` (ae, kf-a, tkf-a,
tkf-a-bones, tkf-r, tkf-r-keep): they run :mod:`~.latent` on the data's joints with the trained
model ``ctx.models["ae"]`` (``mhad_ext train-ae``) and the same filter parameters as the ``kf`` /
``tkf`` methods. Importing this module needs PyTorch."""
from __future__ import annotations

from . import kalman, latent
from .method import MethodContext, filter_kw


def _run(fn, x, mask, ctx: MethodContext, tobit: bool | None, **options):
    kw = {} if tobit is None else filter_kw(ctx, tobit)
    return latent.on_data_joints(fn, x, mask, ctx.models["ae"], ctx.skeleton.joint_names,
                                 **kw, **options)


def hip_height_mm(x, mask, ctx: MethodContext) -> float:
    """The subject's hip height [mm] for the autoencoder (:func:`~.latent.robust_hip_height_mm`
    on the KF + RTS smoothed input, the KF's parameters), once per sequence for every method
    that needs it (ae, ae-tkf-root, tkf-r, tkf-r-keep: :meth:`MethodContext.once`)."""
    model = ctx.models["ae"]
    kw = filter_kw(ctx, False)

    def compute():
        _, x_in, mask_in, _ = latent.model_joints(x, mask, model, ctx.skeleton.joint_names)
        return latent.robust_hip_height_mm(x_in, mask_in, model, **kw)

    return ctx.once("hip_height_mm", x, mask, compute, id(model), kw["fps"], kw["q"], kw["r"])


def reconstruction(x, mask, ctx: MethodContext):
    """``(inner, restore)``: the autoencoder's reconstruction of the data's model joints
    (:func:`~.latent.ae_only`, the hip height of :func:`hip_height_mm`, the input's root path;
    (T, J, 3) float64 mm) and the function that puts it back into the data's joints
    (:func:`~.latent.model_joints`). Made once per sequence for ae, tkf-r and tkf-r-keep
    (:meth:`MethodContext.once`, issue 26.3: three network calls of the same input before);
    read only."""
    model = ctx.models["ae"]
    hip = hip_height_mm(x, mask, ctx)
    _, x_in, mask_in, restore = latent.model_joints(x, mask, model, ctx.skeleton.joint_names)
    inner = ctx.once("ae_reconstruction", x, mask,
                     lambda: latent.ae_only(x_in, mask_in, model, hip_height_mm=hip),
                     id(model), hip)
    return inner, restore


def ae(x, mask, ctx: MethodContext, root_path: str = "input", **options):
    """AE only, the subject's hip height measured on the KF + RTS smoothed input
    (:func:`hip_height_mm`); ``root_path="tkf"``: the horizontal root path from the TKF of the
    input (the filter of the ``tkf`` method) instead of the raw input's
    (:func:`~.latent.ae_only`)."""
    hip = hip_height_mm(x, mask, ctx)
    if root_path == "input" and not options:
        inner, restore = reconstruction(x, mask, ctx)
        return restore(inner.copy())
    if root_path == "input":
        return _run(latent.ae_only, x, mask, ctx, None, hip_height_mm=hip, **options)
    return _run(latent.ae_only, x, mask, ctx, None, root_path=root_path,
                root_filter=filter_kw(ctx, True), hip_height_mm=hip, **options)


def kf_a(x, mask, ctx: MethodContext, **options):
    return _run(latent.kf_a, x, mask, ctx, False, **options)


def tkf_a(x, mask, ctx: MethodContext, **options):
    return _run(latent.tkf_a, x, mask, ctx, True, **options)


def tkf_r(x, mask, ctx: MethodContext, **options):
    return _run(latent.tkf_r, x, mask, ctx, True, hip_height_mm=hip_height_mm(x, mask, ctx),
                reconstruction=reconstruction(x, mask, ctx)[0], **options)


def tkf_r_many(xs, masks, ctxs: list[MethodContext], keep_observed: bool = False) -> list:
    """tkf_r of many sequences: each reconstruction as :func:`tkf_r` makes it, the TKFs batched
    (:func:`~.latent.refined_many`), then each output missing over the input's long gaps."""
    parts, ys, filters, max_gaps_s = [], [], [], []
    for x, mask, ctx in zip(xs, masks, ctxs):
        parts.append(latent.model_joints(x, mask, ctx.models["ae"], ctx.skeleton.joint_names))
        ys.append(reconstruction(x, mask, ctx)[0])
        kw = filter_kw(ctx, True)
        max_gaps_s.append(kw.pop("max_gap_s"))        # applied to the input's gaps, below
        filters.append({**kw, "rts": False})
    outs = latent.refined_many([p[1] for p in parts], [p[2] for p in parts], ys, filters,
                               keep_observed=keep_observed)
    return [restore(kalman.limit_gaps(y, latent.valid_samples(x_in, mask_in), f["fps"], gap_s))
            for (_, x_in, mask_in, restore), y, f, gap_s in zip(parts, outs, filters, max_gaps_s)]


def _assisted_many(xs, masks, ctxs: list[MethodContext], tobit: bool, **options) -> list:
    """kf_a / tkf_a of many sequences, each sequence with its own filter parameters and the
    latent optimisation batched per autoencoder (:func:`~.latent.filter_assisted_many`)."""
    out: list = [None] * len(xs)
    by_model: dict[int, list[int]] = {}
    for i, ctx in enumerate(ctxs):
        by_model.setdefault(id(ctx.models["ae"]), []).append(i)
    for todo in by_model.values():
        model = ctxs[todo[0]].models["ae"]
        parts = [latent.model_joints(xs[i], masks[i], model, ctxs[i].skeleton.joint_names)
                 for i in todo]
        inner = latent.filter_assisted_many([p[1] for p in parts], [p[2] for p in parts], model,
                                            [filter_kw(ctxs[i], tobit) for i in todo],
                                            tobit=tobit, **options)
        for i, (_, _, _, restore), y in zip(todo, parts, inner):
            out[i] = restore(y)
    return out


def kf_a_many(xs, masks, ctxs, **options):
    return _assisted_many(xs, masks, ctxs, False, **options)


def tkf_a_many(xs, masks, ctxs, **options):
    return _assisted_many(xs, masks, ctxs, True, **options)
