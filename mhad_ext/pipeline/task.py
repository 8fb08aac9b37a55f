"""One unit of work: compute one stage for one sequence and write its shard.

Tasks are plain picklable records holding paths, never open HDF5 handles, so any executor
(serial, local processes, Dask workers on other machines sharing the file system) can run them.
The worker writes the shard atomically; only the driver writes the manifest.
"""
from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import MhadExtError
from ..sequence import Sequence
from ..shards.store import array_stats, content_hash, file_sha256, read_sequence, write_shard
from .stage import RawInput, StageContext, get_stage, load_plugins


@dataclass(frozen=True)
class Task:
    stage: str
    seq_id: str
    params: dict
    provenance: dict
    fingerprint: str
    input_paths: dict          # upstream stage -> shard path (absolute)
    raw: RawInput | None
    out_path: str
    dataset: str
    dataset_version: str
    plugins: tuple = ()
    group_paths: dict = field(default_factory=dict)   # member id -> {upstream stage: path}


@dataclass
class TaskResult:
    stage: str
    seq_id: str
    ok: bool
    fingerprint: str
    seconds: float
    n_frames: int = 0
    sha256: str = ""
    size: int = 0
    content_hash: str = ""
    stats: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    error: str = ""
    error_path: str = ""


META_KEYS = ("subject", "action", "repetition", "kinect")


def result_of(seq: Sequence, stage: str, shard: Path, fingerprint: str,
              seconds: float = 0.0) -> TaskResult:
    """The manifest facts of a sequence just written to ``shard`` (hashes, stats, metrics)."""
    return TaskResult(stage, seq.id, True, fingerprint, seconds, n_frames=seq.n_frames,
                      sha256=file_sha256(shard), size=shard.stat().st_size,
                      content_hash=content_hash(seq.arrays), stats=array_stats(seq.arrays),
                      metrics=seq.attrs.get("metrics", {}),
                      meta={k: seq.attrs[k] for k in META_KEYS if k in seq.attrs})


def run_task(task: Task) -> TaskResult:
    """Compute and write one shard; never raises for bad data (the failure is returned)."""
    t0 = time.perf_counter()
    try:
        load_plugins(task.plugins)
        spec = get_stage(task.stage)
        inputs = {name: read_sequence(path, task.seq_id) for name, path in task.input_paths.items()}
        group = {sid: (inputs if sid == task.seq_id else
                       {name: read_sequence(path, sid) for name, path in paths.items()})
                 for sid, paths in task.group_paths.items()}
        seq = spec.compute(StageContext(task.seq_id, dict(task.params), inputs, task.raw, group))
        if not isinstance(seq, Sequence) or seq.id != task.seq_id:
            raise TypeError(f"stage {task.stage} returned {type(seq).__name__} "
                            f"{getattr(seq, 'id', '')!r} for sequence {task.seq_id}")
        seq.params = dict(task.params)
        seq.fingerprint = task.fingerprint
        seq.attrs["_provenance"] = task.provenance
        write_shard(task.out_path, [seq], dataset=task.dataset,
                    dataset_version=task.dataset_version, stage=task.stage)
        return result_of(seq, task.stage, Path(task.out_path), task.fingerprint,
                         time.perf_counter() - t0)
    except MhadExtError as e:
        return TaskResult(task.stage, task.seq_id, False, task.fingerprint,
                          time.perf_counter() - t0, error=str(e), error_path=e.path or "")
    except Exception as e:  # a bug, not bad data: keep the traceback for the report
        tb = traceback.format_exc(limit=-3)
        return TaskResult(task.stage, task.seq_id, False, task.fingerprint,
                          time.perf_counter() - t0,
                          error=f"internal error {type(e).__name__}: {e} (please report this with "
                          f"the traceback)\n{tb}")
