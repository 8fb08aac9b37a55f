"""The dataset manifest: ``OUT/<dataset>/<version>/manifest.json``.

It lists, per stage, every sequence with its status, fingerprint, provenance, shard path (relative
to the version folder), shard size and sha256, and a content hash of its arrays. Only the build
driver writes it, atomically. Loading validates it: sequence ids and shard paths must stay inside
the version folder, so a crafted manifest cannot make a reader open files elsewhere.
"""
from __future__ import annotations

import json
import platform
from pathlib import Path, PurePosixPath

from .. import __version__
from ..errors import ShardError
from ..sequence import check_sequence_id
from .schema import FORMAT_VERSION
from .store import write_text_atomic

MANIFEST_NAME = "manifest.json"
MANIFEST_VERSION = 1


def environment() -> dict[str, str]:
    """Versions that can change floating-point results; recorded to judge exact comparisons."""
    from importlib.metadata import PackageNotFoundError, version

    import h5py

    env = {"python": platform.python_version(), "machine": platform.machine(),
           "system": platform.system(), "hdf5": h5py.version.hdf5_version, "mhad_ext": __version__}
    for dist in ("numpy", "scipy", "h5py", "open3d", "opencv-python-headless"):
        try:
            env[dist] = version(dist)
        except PackageNotFoundError:
            env[dist] = "absent"
    return env


class Manifest:
    """A loaded (or new) manifest; rows are plain dicts."""

    def __init__(self, root: Path, data: dict):
        self.root = Path(root)
        self.data = data

    @property
    def path(self) -> Path:
        return self.root / MANIFEST_NAME

    @classmethod
    def new(cls, root: Path, *, dataset: str, dataset_version: str, description: str = "",
            release_notes: dict | None = None) -> Manifest:
        return cls(root, {
            "manifest_version": MANIFEST_VERSION, "format_version": FORMAT_VERSION,
            "dataset": dataset, "dataset_version": dataset_version,
            "mhad_ext_version": __version__, "description": description,
            "release_notes": release_notes or {}, "environment": environment(),
            "pipeline": {}, "stages": {}})

    @classmethod
    def load(cls, root: str | Path) -> Manifest:
        root = Path(root)
        path = root / MANIFEST_NAME
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise ShardError("no manifest.json here", path=path,
                             fix="point at a dataset version folder OUT/<dataset>/<version> "
                             "written by `mhad_ext build`") from None
        except ValueError as e:
            raise ShardError(f"manifest is not valid JSON ({e})", path=path,
                             fix="restore it from the build (re-run `mhad_ext build`, which "
                             "re-indexes existing shards)") from None
        man = cls(root, data)
        man._check(path)
        return man

    @classmethod
    def load_or_none(cls, root: str | Path) -> Manifest | None:
        return cls.load(root) if (Path(root) / MANIFEST_NAME).is_file() else None

    def _check(self, path: Path) -> None:
        d = self.data
        if not isinstance(d, dict) or not isinstance(d.get("stages"), dict):
            raise ShardError("manifest has no 'stages' table", path=path,
                             fix="re-run `mhad_ext build` to rewrite it")
        if d.get("format_version") != FORMAT_VERSION:
            raise ShardError(f"manifest format_version {d.get('format_version')} is not "
                             f"{FORMAT_VERSION}", path=path,
                             fix="use the mhad_ext version that wrote it, or rebuild")
        for stage, info in d["stages"].items():
            check_sequence_id(stage)
            seqs = info.get("sequences", {}) if isinstance(info, dict) else None
            if not isinstance(seqs, dict):
                raise ShardError(f"stage {stage}: 'sequences' must be a table", path=path,
                                 fix="re-run `mhad_ext build` to rewrite it")
            for seq_id, row in seqs.items():
                try:
                    check_sequence_id(seq_id)
                    if row.get("shard") is not None:
                        self.resolve(row["shard"])
                except (ValueError, AttributeError) as e:
                    raise ShardError(f"stage {stage}, sequence {seq_id!r}: {e}", path=path,
                                     fix="the manifest was edited or crafted; rebuild") from None

    def resolve(self, rel: str) -> Path:
        """Absolute path of a shard path from the manifest; refuses anything outside the root."""
        p = PurePosixPath(rel)
        if p.is_absolute() or ".." in p.parts or not rel or "\\" in rel:
            raise ValueError(f"shard path {rel!r} escapes the dataset folder")
        return self.root.joinpath(*p.parts)

    # --- rows -----------------------------------------------------------------------------
    def stage(self, name: str) -> dict:
        return self.data["stages"].setdefault(name, {"sequences": {}})

    def rows(self, stage: str) -> dict[str, dict]:
        return self.data["stages"].get(stage, {}).get("sequences", {})

    def row(self, stage: str, seq_id: str) -> dict | None:
        return self.rows(stage).get(seq_id)

    def set_row(self, stage: str, seq_id: str, row: dict) -> None:
        self.stage(stage)["sequences"][seq_id] = row

    def save(self) -> None:
        self.data["environment"] = environment()
        for info in self.data["stages"].values():
            info["sequences"] = dict(sorted(info.get("sequences", {}).items()))
        self.root.mkdir(parents=True, exist_ok=True)
        write_text_atomic(self.path, json.dumps(self.data, indent=1, sort_keys=False) + "\n")

    @property
    def final_stage(self) -> str | None:
        return self.data.get("pipeline", {}).get("final_stage")


# Cross-machine tolerance for `compare_manifests`: float32 positions in mm whose libraries differ
# (numpy, BLAS, HDF5 builds) may differ in the last bits; per-array means must agree this well.
STATS_ATOL = 0.01   # mm (or the array's unit)
STATS_RTOL = 1e-6


def compare_manifests(built: dict, expected: dict, *, exact: bool | None = None) -> list[str]:
    """Differences between two manifests' sequences (empty if they agree).

    ``exact`` compares content hashes; by default it is used when both were written in the same
    environment (same Python, numpy, scipy, h5py, HDF5, machine), else the per-array statistics
    are compared within STATS_ATOL + STATS_RTOL·|value|.
    """
    if exact is None:
        exact = built.get("environment") == expected.get("environment")
    diffs = []
    for stage, info in expected.get("stages", {}).items():
        got = built.get("stages", {}).get(stage, {}).get("sequences", {})
        for seq_id, row in info.get("sequences", {}).items():
            other = got.get(seq_id)
            if other is None or other.get("status") != row.get("status"):
                diffs.append(f"{stage}/{seq_id}: status {None if other is None else other.get('status')}"
                             f" != {row.get('status')}")
                continue
            if row.get("status") != "ok":
                continue
            if exact:
                if other["content_hash"] != row["content_hash"]:
                    diffs.append(f"{stage}/{seq_id}: content hash differs")
                continue
            for name, st in row.get("stats", {}).items():
                ost = other.get("stats", {}).get(name)
                if ost is None:
                    diffs.append(f"{stage}/{seq_id}: array {name} missing")
                    continue
                for k, v in st.items():
                    if abs(ost.get(k, float("inf")) - v) > STATS_ATOL + STATS_RTOL * abs(v):
                        diffs.append(f"{stage}/{seq_id}/{name}: {k} {ost.get(k)} != {v}")
        extra = set(got) - set(info.get("sequences", {}))
        if extra:
            diffs.append(f"{stage}: unexpected sequences {sorted(extra)}")
    return diffs
