"""Pipeline TOML files: the dataset's name, semver version and release notes, the stages, and
every stage parameter.

Versioning follows TensorFlow Datasets: MAJOR when existing data or the schema change in a way
that can break user code or results (e.g. a new default sampler, a different joint set); MINOR
when data or fields are added and existing values stay as they were; PATCH for fixes that leave
the schema alone. Every version must have an entry in ``[dataset.release_notes]``.
"""
from __future__ import annotations

import copy
import re
from dataclasses import dataclass, field
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from ..errors import ConfigError
from .stage import get_stage, load_plugins

SEMVER = re.compile(r"^(0|[1-9]\d*)\.(0|[1-9]\d*)\.(0|[1-9]\d*)$")
DEFAULT_PIPELINE = Path(__file__).resolve().parents[2] / "pipelines" / "mhad_extended.toml"


@dataclass
class PipelineConfig:
    """A loaded pipeline: stage order, merged parameters and dataset identity."""

    dataset: str
    version: str
    stages: list[str]
    params: dict[str, dict]
    description: str = ""
    release_notes: dict[str, str] = field(default_factory=dict)
    plugins: list[str] = field(default_factory=list)
    default_input: str = "required"
    synthetic: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def final_stage(self) -> str:
        return self.stages[-1]

    def ancestors(self, stage: str) -> list[str]:
        """``stage`` and every stage it depends on, in pipeline order."""
        if stage not in self.stages:
            raise ConfigError(f"stage {stage!r} is not in this pipeline; its stages are "
                              f"{', '.join(self.stages)}", path=self.path,
                              fix="pass one of them to --stage")
        needed, todo = set(), [stage]
        while todo:
            s = todo.pop()
            if s not in needed:
                needed.add(s)
                todo.extend(get_stage(s).inputs)
        return [s for s in self.stages if s in needed]


def parse_value(text: str):
    """A ``--set`` value as TOML (7, 0.5, true, "x", [1, 2]); bare words become strings."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def load_pipeline(path: str | Path | None = None, overrides: list[str] = ()) -> PipelineConfig:
    """Load a pipeline TOML, apply ``section.key=value`` overrides, and check every name."""
    path = Path(path) if path else DEFAULT_PIPELINE
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError("pipeline file not found", path=path,
                          fix="pass --pipeline pipelines/mhad_extended.toml") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"invalid TOML ({e})", path=path, fix="correct the syntax") from None
    doc = copy.deepcopy(doc)
    for item in overrides:
        _apply_override(doc, item, path)
    ds, pipe = doc.get("dataset", {}), doc.get("pipeline", {})
    for key, table in (("name", ds), ("version", ds), ("stages", pipe)):
        if key not in table:
            raise ConfigError(f"missing {'dataset' if table is ds else 'pipeline'}.{key}",
                              path=path, fix="see pipelines/mhad_extended.toml for the layout")
    version = str(ds["version"])
    if not SEMVER.match(version):
        raise ConfigError(f"dataset.version {version!r} is not semver MAJOR.MINOR.PATCH",
                          path=path, fix='write e.g. version = "1.0.0"')
    notes = {str(k): str(v) for k, v in ds.get("release_notes", {}).items()}
    if version not in notes:
        raise ConfigError(f"dataset.release_notes has no entry for version {version}", path=path,
                          fix=f'add "{version}" = "what changed" under [dataset.release_notes]')
    plugins = list(pipe.get("plugins", []))
    load_plugins(plugins)
    stages = list(pipe["stages"])
    if not stages:
        raise ConfigError("pipeline.stages is empty", path=path, fix="list at least one stage")
    seen: set[str] = set()
    for s in stages:
        spec = get_stage(s)
        for up in spec.inputs:
            if up not in seen:
                raise ConfigError(f"stage {s} reads {up}, which is not listed before it",
                                  path=path, fix=f"list {up} before {s} in pipeline.stages")
        seen.add(s)
    stage_tables = doc.get("stages", {})
    for name, table in stage_tables.items():
        get_stage(name)                    # an unknown stage name is an error (a typo) ...
        _merge_params(name, table, path)   # ... and so is an unknown or mistyped parameter
    params = {s: _merge_params(s, stage_tables.get(s, {}), path) for s in stages}
    return PipelineConfig(dataset=str(ds["name"]), version=version, stages=stages, params=params,
                          description=str(ds.get("description", "")), release_notes=notes,
                          plugins=plugins, default_input=str(pipe.get("default_input", "required")),
                          synthetic=dict(doc.get("synthetic", {})), path=path)


def _merge_params(stage: str, given: dict, path: Path) -> dict:
    defaults = get_stage(stage).defaults
    unknown = set(given) - set(defaults)
    if unknown:
        raise ConfigError(f"unknown parameter(s) {', '.join(f'{stage}.{k}' for k in sorted(unknown))}"
                          f"; {stage} takes {', '.join(sorted(defaults)) or 'no parameters'}",
                          path=path, fix="correct the name in the TOML or in --set")
    merged = dict(defaults)
    for k, v in given.items():
        d = defaults[k]
        ok = (type(v) is type(d) or (isinstance(d, float) and type(v) is int)
              or d is None or v is None)
        if not ok:
            raise ConfigError(f"{stage}.{k} must be {type(d).__name__} like its default {d!r}, "
                              f"got {v!r}", path=path, fix="correct the value")
        merged[k] = float(v) if isinstance(d, float) and type(v) is int else v
    return merged


def _apply_override(doc: dict, item: str, path: Path) -> None:
    key, sep, value = item.partition("=")
    section, dot, name = key.strip().partition(".")
    if not sep or not dot or not section or not name:
        raise ConfigError(f"--set {item!r} must look like section.key=value", path=path,
                          fix="e.g. --set hampel.window_frames=9")
    v = parse_value(value.strip())
    if section in ("dataset", "pipeline", "synthetic"):
        doc.setdefault(section, {})[name] = v
    else:
        doc.setdefault("stages", {}).setdefault(section, {})[name] = v
