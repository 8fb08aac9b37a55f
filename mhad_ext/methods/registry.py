"""The one registry of enhancement methods: its table, :data:`METHODS`, and running them.

Each method is declared once, in :data:`METHODS`: its name, the function it calls (as
``"module:attribute"``, imported only when the method runs, so PyTorch stays optional and the
registry is complete without it), the trained models it needs (kinds of
:data:`mhad_ext.evaluation.run.MODEL_KINDS`), the evaluate parameters it reads with their
defaults, and whether it is in the paper. The CLI's help, the evaluate stage's defaults and
checks, the report and the dataset card all read it.

The types (:class:`~.method.Method`, :class:`~.method.MethodContext`, the shared parameters)
live in :mod:`.method`, which the functions named here import: nothing imports this table back.

An installed package adds methods through the entry-point group ``mhad_ext.methods``
(:data:`ENTRY_POINT_GROUP`, read with :func:`importlib.metadata.entry_points`, as xarray finds
its backends): each entry point is named after its method and points at a :class:`Method`,
e.g. in the package's ``pyproject.toml``::

    [project.entry-points."mhad_ext.methods"]
    my-filter = "my_package.methods:MY_FILTER"   # Method("my-filter", "my_package.f:run", ...)

The registry consults them only for a name that is not built in, so the built-in methods never
read them; the evaluate stage fingerprints the package and version of every installed method
it runs (:func:`installed_method_versions`).
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from ..core.errors import ConfigError, MhadExtError, close_match
from . import kalman
from .method import PARAMS, Method, MethodContext, MethodParam, filter_kw, length_batches

__all__ = ["METHODS", "DEFAULT_METHODS", "BONE_WEIGHT", "needs_of", "method_names",
           "check_method_names", "unavailable", "run_methods", "run_methods_many",
           "ENTRY_POINT_GROUP", "installed_methods", "installed_method_versions",
           # the types, from .method (imported from here by earlier code)
           "PARAMS", "Method", "MethodContext", "MethodParam", "filter_kw", "length_batches"]


_KF, _TKF = ("q", "r", "max_gap_s"), ("q", "r", "tkf_c", "tkf_window_frames", "max_gap_s")


_M = "mhad_ext.methods.adapters"
_AE = "mhad_ext.methods.adapters_ae"
_OURS = "mhad_ext.methods.adapters_ours"
BONE_WEIGHT = 1.0
"""Weight of tkf-a-bones' bone-length term [mm² per mm²], chosen on the published front D-Mocap
of S02 with a model trained on CMU + S02 (docs/results.md)."""

METHODS: dict[str, Method] = {m.name: m for m in (
    Method("raw", f"{_M}:raw", "the input, unchanged", in_paper=True),
    Method("kf", f"{_M}:kf", "constant-velocity Kalman filter", True, params=_KF,
           many=f"{_M}:kf_many"),
    Method("kf-rts", f"{_M}:kf_rts", "KF + RTS smoother", False, params=_KF,
           many=f"{_M}:kf_rts_many"),
    Method("tkf", f"{_M}:tkf", "Tobit KF (Allik et al.) with the adaptive limits of Loumponias "
           "et al. (the paper's refs. [36], [37]), "
           "c and the causal window as tuned (tkf_c, tkf_window_frames): with the default "
           "c = 0.05 the half-width is mostly its 3σ floor, a fixed gate", True, params=_TKF,
           many=f"{_M}:tkf_many"),
    Method("tkf-paper", f"{_M}:tkf", "the paper's velocity-adaptive TKF as written: limits at "
           "the previous estimate ± the largest |Δy| in a window centred at the previous step, "
           "no multiplier (c = 1), and none of our guards (no 3σ floor under the half-width, "
           "the limits not widened to contain the prediction); tests the paper's rule, where "
           "tkf tests the tuned one", True,
           params=("q", "r", "tkf_window_frames", "max_gap_s"),
           options={"c": 1.0, "centred": True, "min_half_width_mm": 0.0,
                    "contain_prediction": False}, many=f"{_M}:tkf_many"),
    Method("tkf-centred", f"{_M}:tkf", "tkf with its window centred at the previous step (the "
           "paper's wording) instead of causal; c as tuned (not in the paper's tables)", False,
           params=_TKF, options={"centred": True}, default=False, many=f"{_M}:tkf_many"),
    Method("tkf-rts", f"{_M}:tkf_rts", "Tobit KF + RTS smoother", False, params=_TKF,
           many=f"{_M}:tkf_rts_many"),
    Method("ekf", f"{_M}:ekf", "EKF on bone angles, our own design for the paper's Table 1 row "
           "(its ref. [61] gives no model): a chain of per-bone filters, each taking its "
           "parent's estimate as exact, a child never correcting its parent; on the published "
           "S01–S02 it worsens the joint-angle error (Table 4)", True, params=("q", "r"),
           many=f"{_M}:ekf_many"),
    Method("ukf", f"{_M}:ukf", "UKF on bone angles, our own design for the paper's Table 1 row "
           "(its ref. [61] gives no model): the EKF's per-bone chain with sigma points; on the "
           "published S01–S02 it worsens the joint-angle error (Table 4)", True,
           params=("q", "r"), many=f"{_M}:ukf_many"),
    Method("ae", f"{_AE}:ae", "Holden's convolutional autoencoder alone; the horizontal root "
           "path it does not model is the raw input's, so its output carries the root's noise",
           True, needs=("ae",), torch=True),
    Method("ae-tkf-root", f"{_AE}:ae", "the autoencoder alone with the TKF's horizontal root "
           "path, as TKF-A has, instead of the raw input's (not in the paper, which does not "
           "say where AE-only's root path comes from)", False, needs=("ae",), params=_TKF,
           options={"root_path": "tkf"}, torch=True),
    Method("kf-a", f"{_AE}:kf_a", "KF-assisted autoencoder (latent optimisation)", True,
           needs=("ae",), params=_KF, torch=True, many=f"{_AE}:kf_a_many"),
    Method("tkf-a", f"{_AE}:tkf_a", "TKF-assisted autoencoder (the paper's method)", True,
           needs=("ae",), params=_TKF, torch=True, many=f"{_AE}:tkf_a_many"),
    Method("tkf-a-bones", f"{_AE}:tkf_a", "TKF-A with the paper's optional bone-length term "
           "(weight 1, the training skeleton's bone lengths scaled to the subject's hip height)",
           True, needs=("ae",), params=_TKF, options={"bone_weight": BONE_WEIGHT}, torch=True,
           many=f"{_AE}:tkf_a_many"),
    Method("tkf-r", f"{_AE}:tkf_r", "autoencoder, then TKF (for drop-out)", True,
           needs=("ae",), params=_TKF, torch=True, many=f"{_AE}:tkf_r_many"),
    Method("tkf-r-keep", f"{_AE}:tkf_r", "TKF-R with the measured samples kept and the "
           "autoencoder's reconstruction only in the gaps (not in the paper)", False,
           needs=("ae",), params=_TKF, options={"keep_observed": True}, torch=True,
           many=f"{_AE}:tkf_r_many"),
    Method("brace-nomodel", f"{_OURS}:brace_nomodel", "ours: bone-length gating + ray "
           "re-estimation + masked RTS", False, params=("max_gap_s",)),
    Method("brace", f"{_OURS}:brace", "ours: BRACE with its denoiser trained on other subjects",
           False, needs=("brace",), params=("max_gap_s",), torch=True),
)}
DEFAULT_METHODS = tuple(n for n, m in METHODS.items() if m.default)
"""The methods run when none are named (the evaluate stage's default ``methods``)."""

ENTRY_POINT_GROUP = "mhad_ext.methods"
"""The entry-point group of installed packages' methods: name = the method's, value =
``"module:attribute"`` of its :class:`Method`."""


def _entry_points(names) -> dict:
    """{name: entry point} of the installed methods among ``names`` that are not built in."""
    wanted = [n for n in names if n not in METHODS]
    if not wanted:
        return {}
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name in wanted}


def _distribution(ep) -> tuple[str, str]:
    """(name, version) of the installed package that declares the entry point ``ep``."""
    dist = ep.dist
    return (dist.metadata["Name"], dist.version) if dist is not None else ("?", "?")


def installed_methods(names) -> dict[str, Method]:
    """{name: :class:`Method`} of the names in ``names`` that an installed package provides
    (entry-point group :data:`ENTRY_POINT_GROUP`) and that are not built in. ConfigError naming
    the package and the fix if its entry point does not load or is not a Method of that name."""
    out = {}
    for name, ep in _entry_points(names).items():
        dist, version = _distribution(ep)
        where = (f"the method {name!r} of the installed package {dist} {version} (entry point "
                 f"{ep.value!r} in group {ENTRY_POINT_GROUP})")
        try:
            method = ep.load()
        except Exception as e:     # the package's own code: say whose, whatever it raised
            raise ConfigError(f"{where} does not load: {type(e).__name__}: {e}",
                              fix=f"fix or reinstall {dist}, or leave {name} out of the "
                              "methods") from e
        if not isinstance(method, Method) or method.name != name:
            raise ConfigError(f"{where} is {method!r}, not a mhad_ext.methods.method.Method "
                              f"named {name!r}", fix=f"point the entry point at "
                              f"Method({name!r}, ...) in {dist}")
        out[name] = method
    return out


def installed_method_versions(names) -> dict[str, str]:
    """{method name: "package version"} of the installed packages' methods among ``names``
    (empty when all are built in): what the evaluate stage adds to its fingerprint, so a new
    version of a plugin recomputes its shards."""
    return {name: " ".join(_distribution(ep)) for name, ep in sorted(_entry_points(names).items())}


def needs_of(name: str) -> tuple[str, ...]:
    """The trained models the method ``name`` needs (none for a name not registered)."""
    m = METHODS.get(name) or installed_methods([name]).get(name)
    return m.needs if m is not None else ()


def model_needs_torch(kind: str) -> bool:
    """Whether a ``kind`` model (``Method.needs``) is used only with PyTorch: a built-in method
    that needs it needs PyTorch (the autoencoder's and BRACE's models; a model kind of plain
    numpy, whose methods do not, is given and used without it)."""
    return any(m.torch for m in METHODS.values() if kind in m.needs)


def method_names(methods: str) -> list[str]:
    """The names in a comma-separated ``methods`` value, in order."""
    return [m.strip() for m in methods.split(",") if m.strip()]


def check_method_names(names, extra: dict | None = None) -> None:
    """ConfigError naming the unknown ones and listing every known method (the built-in ones,
    ``extra`` and the installed packages' methods that are named)."""
    known = {**METHODS, **(extra or {})}
    known.update(installed_methods([n for n in names if n not in known]))
    unknown = [n for n in names if n not in known]
    if unknown:      # list the installed packages' methods too (by name, none loaded)
        from importlib.metadata import entry_points

        known.update({ep.name: None for ep in entry_points(group=ENTRY_POINT_GROUP)
                      if ep.name not in known})
    if unknown or not names:
        raise ConfigError(("unknown method(s) " + ", ".join(n + close_match(n, known)
                                                            for n in unknown) if unknown else
                           "no method named") + "; the known methods are " + ", ".join(known),
                          fix="name some of them, comma-separated, e.g. raw,kf,tkf")


def unavailable(method: Method, models: dict, how_to_get: dict | None = None) -> str | None:
    """Why ``method`` cannot run here (PyTorch missing, a model not given, with how to get one
    from ``how_to_get`` {kind: text}, :data:`mhad_ext.evaluation.run.MODEL_KINDS`), or None."""
    from . import TORCH_INSTALL, torch_import_error

    missing = [n for n in method.needs if n not in models]
    why = []
    if method.torch and torch_import_error() is not None:
        why.append(f"needs PyTorch: {TORCH_INSTALL}")
    if missing:
        hints = [how_to_get[n] for n in missing if n in (how_to_get or {})]
        why.append(f"needs a trained {' and '.join(missing)} model"
                   + (": " + "; ".join(hints) if hints else ""))
    return ", then ".join(why) or None


def run_methods(x, mask, ctx: MethodContext, names, on_method: Callable | None = None,
                extra: dict[str, Method] | None = None,
                how_to_get: dict | None = None) -> tuple[dict, dict, dict]:
    """(outputs, seconds, skipped reasons) of the methods ``names`` on one sequence, in mm.

    Every output is missing (NaN) over the input's runs of missing samples longer than
    ``max_gap_s`` (:func:`~.kalman.limit_gaps`): past that length any filling is invented, so it
    is neither shown nor counted as coverage. ``extra`` adds methods for this call only (a
    user's own, in the same form); ``on_method(name)`` is called before each method runs;
    ``how_to_get``: {model kind: how to get one}, said when a method is skipped without it.
    """
    return run_methods_many([x], [mask], [ctx], names, on_method, extra, how_to_get)[0]


def run_methods_many(xs, masks, ctxs, names, on_method: Callable | None = None,
                     extra: dict[str, Method] | None = None,
                     how_to_get: dict | None = None) -> list[tuple[dict, dict, dict]]:
    """:func:`run_methods` on many sequences (one ``MethodContext`` each), method by method, so
    that a method with a ``many`` function runs once for all of them (:meth:`Method.run_many`).
    Its time is shared among the sequences in proportion to their frames. When it cannot run
    on one of them, each sequence is run alone, so that only that one is skipped and says why.
    Returns one (outputs, seconds, skipped) per sequence."""
    registry = {**METHODS, **(extra or {})}
    check_method_names(names, extra)
    registry.update(installed_methods([n for n in names if n not in registry]))
    xs = [np.asarray(x, np.float64) for x in xs]
    results = [({}, {}, {}) for _ in xs]
    for name in names:
        m = registry[name]
        todo = []
        for i, ctx in enumerate(ctxs):
            why = unavailable(m, ctx.models, how_to_get)
            if why:
                results[i][2][name] = why
            else:
                todo.append(i)
        if not todo:
            continue
        if on_method is not None:
            on_method(name)
        for i, (out, seconds, why) in _run_method(m, todo, xs, masks, ctxs).items():
            outputs, times, skipped = results[i]
            if why is not None:
                skipped[name] = why
                continue
            times[name] = seconds
            valid = np.asarray(masks[i], bool) & np.isfinite(xs[i]).all(axis=-1)
            outputs[name] = kalman.limit_gaps(out, valid, ctxs[i].fps,
                                              ctxs[i].param("max_gap_s"))
    return results


def _run_method(m: Method, todo: list[int], xs, masks, ctxs) -> dict:
    """{i: (output or None, seconds, why it cannot run or None)} of method ``m`` on sequences
    ``todo``: together when it has a ``many`` function, else (or when that fails) one by one."""
    if m.many is not None and len(todo) > 1:
        t0 = time.perf_counter()
        try:
            outs = m.run_many([xs[i] for i in todo], [masks[i] for i in todo],
                              [ctxs[i] for i in todo])
        except (ValueError, MhadExtError):
            pass                                   # one of them cannot run: find which
        else:
            seconds = time.perf_counter() - t0
            frames = sum(len(xs[i]) for i in todo)
            return {i: (np.asarray(out, dtype=np.float64), seconds * len(xs[i]) / frames, None)
                    for i, out in zip(todo, outs)}
    done = {}
    for i in todo:
        t0 = time.perf_counter()
        try:
            out = np.asarray(m.run(xs[i], masks[i], ctxs[i]), dtype=np.float64)
        except (ValueError, MhadExtError) as e:   # cannot run on this data: say why, go on
            done[i] = (None, 0.0, f"cannot run on this data: {e}")
            continue
        done[i] = (out, time.perf_counter() - t0, None)
    return done
