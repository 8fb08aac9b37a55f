"""``mhad_ext enhance PATH --method NAME``: one method on every sequence, written as a dataset of its own."""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from .common import (
    DEFAULT_OUT,
    add_model_arguments,
    add_scheduler_arguments,
    check_scheduler_arguments,
    model_flag_dest,
)


def add_parser(sub) -> None:
    sub.add_parser("enhance", help="run one method on every sequence of a dataset and write "
                   "the result as a dataset of its own (resumable, like a build)",
                   arguments_from=add_arguments)


def add_arguments(n: argparse.ArgumentParser) -> None:
    """The options of ``mhad_ext enhance`` (added when the command is parsed)."""
    n.add_argument("path", help="a dataset version folder (ours, an import, or your own D-Mocap; "
                   "no reference needed)")
    n.add_argument("--method", required=True, help="a registered method (see evaluate --methods)")
    n.add_argument("--stage", help="the stage of PATH to enhance (default: its final stage)")
    add_model_arguments(n, with_methods=False)
    n.add_argument("--max-gap-s", type=float, metavar="S", help="no output over a run of "
                   "missing input longer than this (default 0.5 s)")
    n.add_argument("--out", default=os.environ.get("MHAD_EXT_OUT", DEFAULT_OUT),
                   help="output root (default: ./out); the result goes to "
                   "OUT/<dataset>_<method>/<version>")
    n.add_argument("--force", action="store_true", help="recompute even up-to-date sequences")
    n.add_argument("--workers", type=int, default=1, help="parallel workers (Dask when > 1)")
    add_scheduler_arguments(n)
    n.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args) -> int:
    """``mhad_ext enhance PATH --method NAME [--model M] [--brace-model B] [--out DIR]``."""
    from ..core.errors import ConfigError
    from ..methods.registry import model_needs_torch
    from ..shards.dataset import open_dataset
    from ..stages.enhance import enhance_config
    from ..stages.runner import build

    if args.workers < 1:
        raise ConfigError(f"--workers must be a positive integer, got {args.workers}",
                          fix="e.g. --workers 1")
    check_scheduler_arguments(args)
    from ..evaluation.run import MODEL_KINDS

    given = {k: getattr(args, model_flag_dest(k.flag)) or "" for k in MODEL_KINDS.values()}
    torch_flags = [k.flag for k, v in given.items() if v and model_needs_torch(k.kind)]
    if torch_flags:
        from ..methods import require_torch

        require_torch("enhance " + " / ".join(torch_flags))
    source = open_dataset(args.path, stage=args.stage)
    params = {k.param: v for k, v in given.items()}
    if args.max_gap_s is not None:
        params["max_gap_s"] = args.max_gap_s
    config = enhance_config(source, args.method, stage=source.stage, params=params)
    print(f"enhancing {source.name} {source.version} ({source.stage}, {len(source)} sequences) "
          f"with {args.method}")
    result = build(config=config, out=args.out, raw_root=Path(source.root), force=args.force,
                   workers=args.workers, progress=not args.no_progress, report=False, log=print,
                   scheduler=args.scheduler, connect_timeout_s=args.connect_timeout)
    if result.ok:
        print(f"open it with mhad_ext.open_dataset({str(result.version_dir)!r})")
    return 0 if result.ok else 1
