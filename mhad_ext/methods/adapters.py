"""The functions behind the filter methods of :data:`~.registry.METHODS` (no model, no PyTorch):
each ``run(x_mm, mask, ctx) -> (T, J, 3) mm`` with the registry's shared filter parameters."""
from __future__ import annotations

import numpy as np

from . import articulated, kalman
from .method import MethodContext, filter_kw, length_batches


def raw(x, mask, ctx: MethodContext):
    """The input, NaN where its mask is False."""
    return np.where(np.asarray(mask, bool)[..., None], x, np.nan)


def kf(x, mask, ctx: MethodContext):
    return kalman.kf(x, mask=mask, rts=False, **filter_kw(ctx, False))


def kf_rts(x, mask, ctx: MethodContext):
    return kalman.kf(x, mask=mask, rts=True, **filter_kw(ctx, False))


def tkf(x, mask, ctx: MethodContext, **limits):
    """The Tobit KF; ``limits``: ``c`` and ``centred`` of :func:`~.method.filter_kw`
    (tkf-paper, tkf-centred)."""
    return kalman.tkf(x, mask=mask, rts=False, **filter_kw(ctx, True, **limits))


def tkf_rts(x, mask, ctx: MethodContext):
    return kalman.tkf(x, mask=mask, rts=True, **filter_kw(ctx, True))


def _filter_many(xs, masks, ctxs, tobit: bool, rts: bool, **limits) -> list:
    """kf / kf-rts / tkf / tkf-rts (``limits`` as :func:`tkf` takes them) of many sequences,
    batched by :func:`~.kalman.filter_many`: its per-frame loop serves many takes at once."""
    return kalman.filter_many(xs, masks, [{**filter_kw(ctx, tobit, **limits), "rts": rts}
                                          for ctx in ctxs], tobit=tobit)


def kf_many(xs, masks, ctxs):
    return _filter_many(xs, masks, ctxs, False, False)


def kf_rts_many(xs, masks, ctxs):
    return _filter_many(xs, masks, ctxs, False, True)


def tkf_many(xs, masks, ctxs, **limits):
    return _filter_many(xs, masks, ctxs, True, False, **limits)


def tkf_rts_many(xs, masks, ctxs):
    return _filter_many(xs, masks, ctxs, True, True)


def _articulated(fn, x, mask, ctx: MethodContext):
    return _articulated_many(fn, [x], [mask], [ctx])[0]


ARTICULATED_BATCH_FRAMES = 8192
"""Padded frames that :func:`_articulated_many` filters in one vectorised call (its per-frame
Python loop then serves many sequences at once: bench/bench_articulated.py)."""


def _articulated_many(fn, xs, masks, ctxs) -> list:
    """The EKF / UKF of many sequences, those of equal frame rate, parameters and skeleton in
    vectorised calls over groups of similar length, each padded at its end with missing frames.
    The filters are causal (no smoother), so the padding after a sequence changes nothing of
    its estimates, nor its median bone lengths or bone frames (from its valid samples only):
    the results equal one call per sequence (tests/methods/test_articulated.py)."""
    out: list = [None] * len(xs)
    groups: dict = {}
    for i, ctx in enumerate(ctxs):
        kw = filter_kw(ctx, False)      # the root's KF and every joint's r are the kf's
        key = (ctx.fps, kw["r"], kw["q"], tuple(ctx.skeleton.parents))
        groups.setdefault(key, []).append(i)
    for (fps, r, q, parents), todo in groups.items():
        for batch in length_batches([len(xs[i]) for i in todo], ARTICULATED_BATCH_FRAMES):
            idx = [todo[b] for b in batch]
            n = max(len(xs[i]) for i in idx)
            z = np.full((n, len(idx)) + np.shape(xs[idx[0]])[1:], np.nan)
            valid = np.zeros(z.shape[:-1], bool)
            for s, i in enumerate(idx):
                z[:len(xs[i]), s] = xs[i]
                valid[:len(xs[i]), s] = True if masks[i] is None else masks[i]
            est = fn(z, valid, parents, fps, r_mm2=r, root_q_mm2_s3=q)[0]
            for s, i in enumerate(idx):
                out[i] = est[:len(xs[i]), s]
    return out


def ekf_many(xs, masks, ctxs):
    return _articulated_many(articulated.ekf, xs, masks, ctxs)


def ukf_many(xs, masks, ctxs):
    return _articulated_many(articulated.ukf, xs, masks, ctxs)


def ekf(x, mask, ctx: MethodContext):
    return _articulated(articulated.ekf, x, mask, ctx)


def ukf(x, mask, ctx: MethodContext):
    return _articulated(articulated.ukf, x, mask, ctx)
