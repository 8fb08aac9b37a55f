"""``mhad_ext evaluate PATH``: the enhancement methods on a dataset, scored against its reference."""
from __future__ import annotations

import argparse

from .common import (
    add_model_arguments,
    add_scheduler_arguments,
    check_scheduler_arguments,
    model_flag_dest,
)


def add_parser(sub) -> None:
    sub.add_parser("evaluate", help="run the enhancement methods on a dataset and write "
                   "report.md, report.json and figures", arguments_from=add_arguments)


def add_arguments(e: argparse.ArgumentParser) -> None:
    """The options of ``mhad_ext evaluate`` (added when the command is parsed: they read the
    model table, which imports the registry)."""
    e.add_argument("path", help="a dataset (version folder) with a reference field")
    e.add_argument("--stage", help="stage to evaluate (default: the final stage)")
    e.add_argument("--methods", default=None, help="comma-separated (default: all)")
    add_model_arguments(e, with_methods=True)
    e.add_argument("--cross-subject", action="store_true", help="per subject, train BRACE "
                   "and the autoencoder on the other subjects' data only (neither model sees "
                   "the evaluated subject; --model / --brace-model replace that kind) and "
                   "evaluate the subject with them; the autoencoders are saved as "
                   "OUT/models/ae_heldout_S<NN>.pt and reused only when trained on the same "
                   "data with the same settings")
    e.add_argument("--ae-train", action="append", metavar="PATH", help="with --cross-subject: "
                   "clean mocap added to every fold's autoencoder training (repeatable), "
                   "each sequence's reference field; e.g. a CMU build with --set "
                   "cmu.skeleton=MHAD16P --set cmu.floor=min_foot (its OUT/cmu_simulated/"
                   "<version>/simulate folder, field clean)")
    e.add_argument("--ae-epochs", type=int, metavar="N", help="with --cross-subject: training "
                   "epochs of each fold's autoencoder (default 100; windows of 120 frames "
                   "every 20 frames, batch 16, Adam lr 3e-4, 1 torch thread)")
    e.add_argument("--ae-window", type=int, metavar="FRAMES", help="with --cross-subject: "
                   "training window of each fold's autoencoder, an even number of frames "
                   "(default 120); every fold needs sequences at least this long")
    e.add_argument("--ae-augment-yaw", action="store_true", help="with --cross-subject: train "
                   "the fold autoencoders with random rotations about the vertical axis (not in "
                   "the paper; see train-ae --augment-yaw)")
    e.add_argument("--tune-filters", action="store_true", help="with --cross-subject: choose "
                   "the filters' q, r and c per fold on a small grid, by the TKF's error on "
                   "the training subjects only (nested); the report records the choices")
    e.add_argument("--paper-protocol", action="store_true", help="also score every method "
                   "with the paper's bias removal after recovery (it uses the reference: rows "
                   "labelled '(paper protocol)')")
    e.add_argument("--max-gap-s", type=float, default=None, metavar="S", help="the longest "
                   "run of missing input (seconds) a method's output may bridge; over a longer "
                   "one the output is missing (default 0.5; inf bridges every gap)")
    e.add_argument("--out", help="report folder (default: PATH/evaluation)")
    e.add_argument("--workers", type=int, default=1, help="processes running the methods, "
                   "one PyTorch thread each (default 1, not the cores available: each holds "
                   "its own copy of the data and models, about 0.6 GB; e.g. 2 on 2 free cores)")
    add_scheduler_arguments(e)


def run(args) -> int:
    """``mhad_ext evaluate PATH [--methods ...] [--model AE.pt] [--brace-model B]
    [--cross-subject [--ae-train PATH ...] [--ae-epochs N]] [--out DIR]``: every method on every
    sequence, scored against the reference; report.md / report.json / figures in DIR."""
    from ..core.errors import ConfigError
    from ..evaluation import evaluate_dataset
    from ..methods import require_torch
    from ..methods.registry import (
        DEFAULT_METHODS,
        check_method_names,
        method_names,
        model_needs_torch,
        needs_of,
    )

    if (args.ae_train or args.ae_epochs is not None or args.ae_augment_yaw
            or args.ae_window is not None) and not args.cross_subject:
        raise ConfigError("--ae-train, --ae-epochs, --ae-window and --ae-augment-yaw set the "
                          "per-subject autoencoder training "
                          "of --cross-subject", fix="add --cross-subject, or train a model with "
                          "`mhad_ext train-ae` and pass it with --model")
    if args.ae_epochs is not None and args.ae_epochs < 1:
        raise ConfigError(f"--ae-epochs must be a positive number of epochs, got {args.ae_epochs}",
                          fix="e.g. --ae-epochs 100")
    if args.ae_window is not None and (args.ae_window < 2 or args.ae_window % 2):
        raise ConfigError(f"--ae-window must be an even number of frames ≥ 2 (the autoencoder "
                          f"pools pairs of frames), got {args.ae_window}",
                          fix="e.g. --ae-window 120")
    if args.tune_filters and not args.cross_subject:
        raise ConfigError("--tune-filters tunes the filter parameters per fold of "
                          "--cross-subject", fix="add --cross-subject, or leave out "
                          "--tune-filters")
    if args.max_gap_s is not None and not args.max_gap_s >= 0:
        raise ConfigError(f"--max-gap-s must be a number of seconds ≥ 0, got {args.max_gap_s:g}",
                          fix="e.g. --max-gap-s 0.5 (inf bridges every gap)")
    if args.workers < 1:
        raise ConfigError(f"--workers must be a positive integer, got {args.workers}",
                          fix="e.g. --workers 2 (two processes)")
    check_scheduler_arguments(args)

    methods = method_names(args.methods) if args.methods else list(DEFAULT_METHODS)
    try:
        check_method_names(methods)
    except ConfigError as e:
        raise ConfigError(f"--methods {args.methods!r}: {e.reason}",
                          fix="pass some of them, comma-separated, e.g. --methods raw,kf,tkf") from None
    from ..evaluation.run import MODEL_KINDS, load_models

    given = {k.kind: getattr(args, model_flag_dest(k.flag)) for k in MODEL_KINDS.values()}
    for k in MODEL_KINDS.values():
        if given[k.kind] and model_needs_torch(k.kind):
            require_torch(f"evaluate {k.flag}")
    to_train = sorted({kind for m in methods for kind in needs_of(m) if not given.get(kind)})
    if args.cross_subject and to_train:
        no_model = ",".join(m for m in methods if not needs_of(m))
        require_torch(f"evaluate --cross-subject (it trains the {' and '.join(to_train)} "
                      "models per subject)",
                      fix=f"without PyTorch, evaluate only the methods that need no model: "
                      f"--methods {no_model}"
                      if no_model else None)
    models, _ = load_models(given)
    # the fold models' epochs: a bar on a terminal, a plain line every few seconds in a log
    ae_training = {"extra_train": tuple(args.ae_train or ()), "progress": True}
    if args.ae_epochs is not None:
        ae_training["epochs"] = args.ae_epochs
    if args.ae_window is not None:
        ae_training["window_frames"] = args.ae_window
    if args.ae_augment_yaw:
        ae_training["augment_yaw"] = True
    params = {} if args.max_gap_s is None else {"max_gap_s": args.max_gap_s}
    r = evaluate_dataset(args.path, stage=args.stage, methods=methods, models=models,
                         out_dir=args.out, cross_subject=args.cross_subject,
                         ae_training=ae_training, params=params, progress=True,
                         tune_filters=args.tune_filters, paper_protocol=args.paper_protocol,
                         workers=args.workers, scheduler=args.scheduler,
                         connect_timeout_s=args.connect_timeout)
    for name, why in r["skipped"].items():
        print(f"skipped {name}: {why}")
    return 0
