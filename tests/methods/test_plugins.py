"""A method from an installed package runs in mhad_ext: the registry finds it through the
entry-point group ``mhad_ext.methods`` (importlib.metadata, as xarray finds its backends), the
build's evaluate stage and ``mhad_ext evaluate`` run it, and the stage's fingerprint holds the
package's name and version, so a new version recomputes only that stage.

The package is real: the test writes its module and its ``.dist-info`` (METADATA and
entry_points.txt, as pip writes them) into a folder on the path, and importlib.metadata reads
them; entry_points is not patched. The oracle is numpy here: the toy method adds a fixed
vector to every valid sample.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import REPO, noisy_dataset

from mhad_ext.cli import main
from mhad_ext.core.errors import ConfigError
from mhad_ext.methods.registry import (
    check_method_names,
    installed_method_versions,
    installed_methods,
    needs_of,
)
from mhad_ext.shards.dataset import open_dataset

SHIFT_MM = np.array([10.0, -20.0, 5.0])

PLUGIN = '''"""A user's enhancement method, installed as a package of its own."""
import numpy as np

from mhad_ext.methods.method import Method


def shift(x, mask, ctx):
    return np.where(np.asarray(mask, bool)[..., None], x + np.array([10.0, -20.0, 5.0]), np.nan)


TOY_SHIFT = Method("toy-shift", "toy_mhad_plugin:shift", "the input shifted by a fixed vector",
                   in_paper=False, default=False)
NOT_A_METHOD = 42
'''


def install_plugin(site: Path, version: str = "1.2.3", target: str = "TOY_SHIFT") -> Path:
    """The package ``toy-mhad-plugin`` VERSION in ``site`` (its module and its dist-info, as
    pip installs them), its entry point ``toy-shift`` pointing at ``target``; returns site."""
    (site / "toy_mhad_plugin").mkdir(parents=True, exist_ok=True)
    (site / "toy_mhad_plugin" / "__init__.py").write_text(PLUGIN)
    for old in site.glob("toy_mhad_plugin-*.dist-info"):      # an upgrade replaces it
        for f in old.iterdir():
            f.unlink()
        old.rmdir()
    info = site / f"toy_mhad_plugin-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: toy-mhad-plugin\n"
                                   f"Version: {version}\n")
    (info / "entry_points.txt").write_text(f"[mhad_ext.methods]\ntoy-shift = "
                                           f"toy_mhad_plugin:{target}\n")
    return site


@pytest.fixture
def plugin_on_path(tmp_path, monkeypatch):
    site = install_plugin(tmp_path / "site")
    monkeypatch.syspath_prepend(str(site))          # also invalidates the import caches
    yield site
    sys.modules.pop("toy_mhad_plugin", None)


def test_the_registry_finds_an_installed_method_by_name(plugin_on_path):
    assert list(installed_methods(["raw", "toy-shift"])) == ["toy-shift"]
    assert installed_method_versions(["raw", "kf", "toy-shift"]) == {
        "toy-shift": "toy-mhad-plugin 1.2.3"}
    assert installed_method_versions(["raw", "kf"]) == {}     # built-ins read no entry point
    check_method_names(["raw", "toy-shift"])
    assert needs_of("toy-shift") == ()
    with pytest.raises(ConfigError, match=r"unknown method\(s\) toy-shif \(did you mean "
                       r"'toy-shift'\?\); the known methods are raw, .*, brace, toy-shift Fix"):
        check_method_names(["toy-shif"])


def test_a_broken_plugin_names_its_package_and_the_fix(plugin_on_path):
    install_plugin(plugin_on_path, target="NOT_A_METHOD")
    with pytest.raises(ConfigError) as e:
        check_method_names(["toy-shift"])
    assert "installed package toy-mhad-plugin 1.2.3" in str(e.value)
    assert "not a mhad_ext.methods.method.Method named 'toy-shift'" in str(e.value)
    assert "Fix: point the entry point at Method('toy-shift', ...) in toy-mhad-plugin" in str(e.value)
    install_plugin(plugin_on_path, target="MISSING")
    with pytest.raises(ConfigError, match="does not load: AttributeError.*Fix: fix or "
                       "reinstall toy-mhad-plugin"):
        check_method_names(["toy-shift"])


def _shift_mpjpe_mm(path) -> float:
    """The toy's MPJPE [mm] computed here: the input + SHIFT_MM against the reference, over
    the samples valid in both."""
    errors = []
    for seq in open_dataset(path):
        x, ref = seq.positions.astype(np.float64), seq.reference_positions.astype(np.float64)
        ok = seq.mask & seq.reference_mask
        errors.append(np.linalg.norm(x + SHIFT_MM - ref, axis=-1)[ok])
    return float(np.concatenate(errors).mean())


@pytest.mark.slow
def test_mhad_ext_evaluate_scores_an_installed_method(plugin_on_path, tmp_path):
    src = noisy_dataset(tmp_path / "v", n=2, frames=90)
    assert main(["evaluate", str(src), "--methods", "raw,toy-shift", "--out",
                 str(tmp_path / "eval")]) == 0
    report = json.loads((tmp_path / "eval" / "report.json").read_text())
    assert np.isclose(report["methods"]["toy-shift"]["mpjpe_mm"], _shift_mpjpe_mm(src),
                      rtol=1e-9)


@pytest.mark.slow   # a one-sequence build and two status runs in fresh processes (~6 s CPU)
def test_the_build_runs_an_installed_method_and_fingerprints_its_version(tmp_path):
    """``mhad_ext build`` (one sequence of the default pipeline, in a fresh process as a user
    runs it) writes the plugin's field; after an upgrade of the plugin ``status`` finds only the
    evaluate stage stale, naming the two versions."""
    site = install_plugin(tmp_path / "site")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(REPO)])}
    args = ["--out", str(tmp_path / "out"), "--only", "S01_A01_R01",
            "--set", "evaluate.methods=raw,toy-shift"]

    def cli(*argv):
        r = subprocess.run([sys.executable, "-m", "mhad_ext", *argv, *args], cwd=tmp_path,
                           env=env, capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, r.stdout + r.stderr
        return r.stdout

    cli("build", "--no-progress")
    vdir = next((tmp_path / "out").glob("*/*/evaluate")).parent
    seq = open_dataset(vdir, stage="evaluate")["S01_A01_R01"]
    x = seq.positions.astype(np.float64)
    ok = seq.mask
    np.testing.assert_allclose(seq.arrays["enh_toy-shift"][ok], (x + SHIFT_MM)[ok], atol=1e-3)
    assert "up to date S01_A01_R01" in cli("status", "-v").split("evaluate:")[1]

    install_plugin(site, version="1.2.4")
    status = cli("status", "-v")
    before, evaluate = status.split("evaluate:")
    assert "stale" not in before                      # the stages before evaluate: unchanged
    assert ("parameter evaluate.installed_methods changed ({'toy-shift': 'toy-mhad-plugin "
            "1.2.3'} → {'toy-shift': 'toy-mhad-plugin 1.2.4'})") in evaluate
