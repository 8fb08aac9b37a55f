"""What every benchmark shares: the best-of-N timer, the environment record and the atomic
results file. Imported by the bench scripts, which run from bench/ (``python bench/x.py``)."""
from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from mhad_ext.atomic import write_text_atomic


def best_time_s(func, repeats: int):
    """Best wall time [s] of ``repeats`` calls of ``func``, and the last result."""
    best, result = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        result = func()
        best = min(best, time.perf_counter() - start)
    return best, result


def environment(**versions) -> dict:
    """Python, numpy, CPU count and machine, plus the given package versions."""
    return {"python": sys.version.split()[0], "numpy": np.__version__, **versions,
            "cpus": os.cpu_count(), "machine": platform.machine()}


def write_results(path: Path, report: dict) -> None:
    """``report`` as indented JSON at ``path`` (atomically), and say so."""
    write_text_atomic(path, json.dumps(report, indent=2) + "\n")
    print(f"\nwritten {path}")
