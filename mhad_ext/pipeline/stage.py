"""Stage declarations and the stage registry.

A stage is a function from arrays to arrays plus a declaration: its name, the stages it reads,
its parameters with defaults, and a code version. Bump ``code_version`` whenever a change to the
stage alters its output: every shard it wrote becomes stale, and ``status`` says why.

A *source* stage reads raw files instead of upstream shards: its ``discover(raw_root, params)``
lists the sequences it can build and the raw files each depends on, which enter the fingerprint.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from ..errors import ConfigError
from ..sequence import Sequence


@dataclass(frozen=True)
class RawInput:
    """The raw files behind one sequence of a source stage.

    ``files`` are relative to ``root``, or ``"label:relative/path"`` relative to
    ``roots[label]`` (e.g. OpenPose output kept outside the MHAD tree). Only these relative
    names and the files' contents enter the fingerprint, never the absolute roots.
    """

    root: str
    files: tuple[str, ...]
    meta: dict = field(default_factory=dict)
    roots: dict = field(default_factory=dict)

    def path(self, rel: str) -> Path:
        label, sep, rest = rel.partition(":")
        if sep and label in self.roots:
            return Path(self.roots[label]) / rest
        return Path(self.root) / rel


@dataclass
class StageContext:
    """What a stage's ``compute`` receives for one sequence.

    ``group`` holds, for a stage declared with ``group_by``, the upstream sequences of every
    member of this sequence's group (this one included): {sequence id: {stage: Sequence}}.
    """

    seq_id: str
    params: dict
    inputs: dict[str, Sequence]
    raw: RawInput | None = None
    group: dict[str, dict[str, Sequence]] = field(default_factory=dict)


@dataclass(frozen=True)
class StageSpec:
    """A stage: ``compute(ctx) -> Sequence`` plus what its output depends on."""

    name: str
    code_version: str
    defaults: dict
    compute: Callable[[StageContext], Sequence]
    inputs: tuple[str, ...] = ()
    discover: Callable[[Path, dict], dict[str, RawInput]] | None = None
    summarize: Callable[[dict[str, dict]], list[str]] | None = None
    description: str = ""
    #: parameters naming folders: passed to the stage but kept out of the fingerprint, since
    #: moving data must not make shards stale (the files' contents are fingerprinted instead)
    path_params: tuple[str, ...] = ()
    #: parameters naming a file whose *content* the output depends on (a trained model): in the
    #: fingerprint by its sha256, not by its path, so a new model rebuilds and a moved one does
    #: not (also list them in ``path_params``)
    content_params: tuple[str, ...] = ()
    #: for stages that fit something across sequences (e.g. one registration per subject):
    #: (sequence id, params) -> group key, or None for "this sequence alone"
    group_by: Callable[[str, dict], str | None] | None = None

    @property
    def is_source(self) -> bool:
        return self.discover is not None


REGISTRY: dict[str, StageSpec] = {}
BUILTIN_MODULES: tuple[str, ...] = ("mhad_ext.stages",)


def register_stage(spec: StageSpec) -> StageSpec:
    """Add ``spec`` to the registry (re-registering the same name replaces it)."""
    if spec.is_source == bool(spec.inputs):
        raise ValueError(f"stage {spec.name}: a stage has either upstream inputs or discover()")
    REGISTRY[spec.name] = spec
    return spec


def load_plugins(modules: list[str] | tuple[str, ...] = ()) -> None:
    """Import the built-in stages and any plugin modules (which call :func:`register_stage`)."""
    for mod in (*BUILTIN_MODULES, *modules):
        try:
            importlib.import_module(mod)
        except ImportError as e:
            raise ConfigError(f"cannot import stage module {mod!r} ({e})",
                              fix="install it or add its folder to PYTHONPATH; plugin modules are "
                              "listed under [pipeline] plugins in the pipeline TOML") from None


def get_stage(name: str) -> StageSpec:
    try:
        return REGISTRY[name]
    except KeyError:
        raise ConfigError(f"unknown stage {name!r}; known stages: {', '.join(sorted(REGISTRY))}",
                          fix="check the stage names in the pipeline TOML") from None
