"""What the CLI does without being told: `info` shapes, where `card` writes, which raw folder
`status` checks, and progress output that stays readable in a log."""
from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import REPO

from mhad_ext.cli import main
from mhad_ext.core.progress import LineProgress, progress
from mhad_ext.outputs.card import render_card
from mhad_ext.pipeline.config import load_pipeline
from mhad_ext.synth.tree import ensure_synthetic_tree, generate_tree

TINY = {"subjects": 1, "actions": 1, "seconds": 0.5}


def version_dir(out: Path) -> Path:
    config = load_pipeline()
    return out / config.dataset / config.version


def test_info_prints_per_frame_and_per_sequence_shapes(default_out, capsys):
    vdir = version_dir(default_out)
    assert main(["info", str(vdir), "--stage", "register"]) == 0
    text = capsys.readouterr().out
    assert "R float64(3, 3)" in text and "t_mm float64(3,)" in text          # per sequence
    assert "positions float32(T, 16, 3)" in text and "mask bool(T, 16)" in text  # per frame
    assert "time_s float64(T,)" in text
    assert main(["info", str(vdir), "--stage", "debias"]) == 0
    text = capsys.readouterr().out
    assert "bias_offsets_mm float64(16, 3)" in text and "bias_corrected bool(16,)" in text


def test_card_is_written_beside_the_manifest_by_default(default_out, tmp_path, monkeypatch,
                                                        capsys):
    vdir = tmp_path / "v"
    shutil.copytree(version_dir(default_out), vdir)
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    assert main(["card", str(vdir)]) == 0
    assert capsys.readouterr().out.splitlines() == [f"wrote {vdir / 'DATASET_CARD.md'}",
                                                     f"wrote {vdir / 'croissant.json'}"]
    assert not (tmp_path / "DATASET_CARD.md").exists()       # the working folder is untouched
    assert (vdir / "DATASET_CARD.md").read_text() == render_card(vdir)
    assert main(["card", str(vdir), "--out", "elsewhere.md"]) == 0        # `make card` does this
    assert (tmp_path / "elsewhere.md").read_text() == render_card(vdir)


def tiny_pipeline(tmp_path: Path) -> Path:
    """The default pipeline with a one-sequence 0.5 s synthetic default input."""
    lines, kept, inside = (REPO / "pipelines" / "mhad_extended.toml").read_text().splitlines(), [], False
    for line in lines:                    # the file without its [synthetic] table's values
        if line.startswith("["):
            inside = line == "[synthetic]"
        if not inside or line.startswith("#"):
            kept.append(line)
    synthetic = "[synthetic]\n" + "".join(f"{k} = {v}\n" for k, v in TINY.items())
    path = tmp_path / "tiny.toml"
    path.write_text("\n".join(kept) + "\n\n" + synthetic)
    return path


@pytest.fixture
def tiny(tmp_path, monkeypatch):
    """(pipeline, its generated synthetic default tree) in a cache of this test's own."""
    monkeypatch.setenv("MHAD_EXT_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("MHAD_ROOT", raising=False)
    pipe = tiny_pipeline(tmp_path)
    tree = ensure_synthetic_tree(load_pipeline(pipe).synthetic, log=lambda *a: None)
    return pipe, tree


@pytest.mark.slow
def test_status_checks_the_raw_folder_the_build_used(tiny, tmp_path, capsys):
    pipe, default_tree = tiny
    other = generate_tree(tmp_path / "other", {**TINY, "seed": 1}, log=lambda *a: None)
    copy = tmp_path / "copy"
    shutil.copytree(other, copy)
    out = tmp_path / "out"
    common = ["--pipeline", str(pipe), "--out", str(out), "--stage", "mocap"]
    assert main(["build", *common, "--raw-root", str(copy), "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["status", *common]) == 0                    # no --raw-root, no MHAD_ROOT
    text = capsys.readouterr().out
    assert f"raw input: {copy.resolve()} (the last build's --raw-root)" in text
    assert "mocap: 1 sequences: 1 up-to-date" in text
    man = json.loads((version_dir(out) / "manifest.json").read_text())
    assert man["raw_root"] == {"path": str(copy.resolve()), "given_by": "--raw-root"}
    # --raw-root still decides when given: the default tree is other data
    assert main(["status", *common, "--raw-root", str(default_tree)]) == 0
    text = capsys.readouterr().out
    assert f"raw input: {default_tree} (--raw-root)" in text and "1 stale" in text


def test_status_after_a_default_build_follows_the_pipeline_default(tiny, tmp_path, capsys):
    pipe, default_tree = tiny
    common = ["--pipeline", str(pipe), "--out", str(tmp_path / "out"), "--stage", "mocap"]
    assert main(["build", *common, "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["status", *common]) == 0
    text = capsys.readouterr().out
    assert f"raw input: {default_tree} (the pipeline's synthetic default)" in text
    assert "1 up-to-date" in text


def test_status_of_the_default_build_loads_only_its_stages_and_neither_cv2_nor_open3d(
        default_out):
    """`mhad_ext status` plans the default build with the stages its pipeline names, handed to
    the engine by the caller, and the libraries they need at import time: not OpenCV or Open3D
    (the renderer and the estimate's undistortion import them where they run), nor the stages of
    other pipelines (cmu, simulate, published, ...), read from sys.modules in a fresh process
    (the build runner and the release importer live in stages/ but register no stage)."""
    code = ("import json, sys\nfrom mhad_ext.cli import main\n"
            f"rc = main(['status', '--out', {str(default_out)!r}])\n"
            "print(json.dumps({'rc': rc, 'modules': sorted(m for m in sys.modules if m in "
            "('cv2', 'open3d') or m.startswith('mhad_ext.stages.') and m not in "
            "('mhad_ext.stages.runner', 'mhad_ext.stages.importer'))}))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=os.environ.copy(), cwd=REPO, check=True)
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["rc"] == 0 and "6 up-to-date" in r.stdout
    config = load_pipeline()
    assert got["modules"] == sorted(f"mhad_ext.stages.{s}" for s in config.stages), got


@pytest.mark.slow
def test_progress_in_a_log_has_no_carriage_returns(tiny, tmp_path):
    """A build with its progress bars on, stderr to a file (as in CI or a batch job)."""
    pipe, tree = tiny
    log = tmp_path / "stderr.txt"
    with open(log, "wb") as err:
        rc = subprocess.run([sys.executable, "-m", "mhad_ext", "build", "--pipeline", str(pipe),
                             "--out", str(tmp_path / "out"), "--stage", "estimate"],
                            stdout=subprocess.DEVNULL, stderr=err, env=os.environ.copy(),
                            cwd=tmp_path).returncode
    assert rc == 0
    assert b"\r" not in log.read_bytes()


def test_progress_lines_for_logs_and_a_bar_for_terminals():
    buf = io.StringIO()                                       # not a terminal
    bar = progress(range(3), desc="train-ae", unit="epoch", file=buf)
    assert isinstance(bar, LineProgress)
    bar.every_s = 0.0
    for _ in bar:
        bar.set_postfix(loss="0.5")
    lines = buf.getvalue().splitlines()
    assert any(line.startswith("train-ae: 1/3 epoch (33 %), ") and line.endswith("; loss=0.5")
               for line in lines), lines
    assert lines[-1].startswith("train-ae: 3/3 epoch") and "\r" not in buf.getvalue()
    quiet = io.StringIO()                                     # a short loop prints nothing
    for _ in progress(range(3), desc="x", file=quiet):
        pass
    assert quiet.getvalue() == ""

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    from tqdm import tqdm

    bar = progress(range(3), desc="x", file=Terminal())
    assert isinstance(bar, tqdm)
    bar.close()
