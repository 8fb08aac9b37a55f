"""Progress on every long wait, in order, and a Ctrl-C that stops what it says it stops
(issue 25): synthetic generation per take, the cross-subject fold models per epoch, BRACE fold
models reused as the autoencoders are."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import noisy_dataset  # noqa: E402

from mhad_ext.methods import torch_import_error
from mhad_ext.shards.dataset import open_dataset


def _env(tmp_path) -> dict:
    """The environment of a user's shell: a cache of its own, and stdout buffered as Python
    buffers it when it is not a terminal (no PYTHONUNBUFFERED)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    env["MHAD_EXT_CACHE"] = str(tmp_path / "cache")
    return env


@pytest.mark.slow
def test_synthetic_generation_shows_each_take_and_the_log_keeps_the_order(tmp_path):
    """A build that first generates its synthetic tree, with stdout and stderr in one log: the
    line announcing the generation (stdout) comes before the per-take progress (stderr), which
    comes before the generation's summary and the plan (stdout)."""
    r = subprocess.run(
        [sys.executable, "-m", "mhad_ext", "build", "--out", str(tmp_path / "out"), "--dry-run",
         "--set", "synthetic.subjects=1", "--set", "synthetic.actions=1",
         "--set", "synthetic.seconds=0.5", "--set", "synthetic.workers=1"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env(tmp_path),
        timeout=300)
    assert r.returncode == 0, r.stdout
    lines = r.stdout.splitlines()

    def first(prefix: str) -> int:
        return next(i for i, ln in enumerate(lines) if ln.startswith(prefix))
    take = first("synthetic tree: 1/1 takes (100 %)")
    assert first("generating the synthetic MHAD tree") < take < \
        first("synthetic tree: 1 sequences in") < first("mocap: 1 sequences"), r.stdout


def _is_worker(pid: int) -> bool:
    try:
        return b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:            # gone
        return False


def _spawn_workers(pid: int) -> list[int]:
    """The multiprocessing workers (spawn) among ``pid``'s children (Linux /proc)."""
    try:
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return []
    return [int(k) for k in kids if _is_worker(int(k))]


@pytest.mark.slow
def test_ctrl_c_during_synthetic_generation_stops_the_workers_and_says_it_starts_again(tmp_path):
    out = tmp_path / "tree"
    p = subprocess.Popen([sys.executable, "-m", "mhad_ext", "synth", "--out", str(out),
                          "--subjects", "1", "--actions", "4", "--seconds", "4"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         env=_env(tmp_path),
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 60
    workers = []
    while len(workers) < 2 and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.2)
        workers = _spawn_workers(p.pid)
    assert len(workers) == 2, "the generation did not start its 2 workers"
    time.sleep(2.0)                                    # the workers are inside their takes
    p.send_signal(signal.SIGINT)                       # to the parent alone, not the group
    t0 = time.monotonic()
    try:
        printed, _ = p.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        p.kill()
        printed, _ = p.communicate()
        pytest.fail(f"still running 15 s after Ctrl-C: {printed}")
    assert time.monotonic() - t0 < 15
    assert p.returncode == 130, printed
    assert "generates it again from the first take" in printed
    assert "finished shards are kept" not in printed
    time.sleep(0.5)
    alive = [w for w in workers if _is_worker(w)]
    assert not alive, f"workers {alive} went on after Ctrl-C"
    assert not out.exists() and not list(tmp_path.glob(".tree.tmp-*"))   # nothing half-made


needs_torch = pytest.mark.skipif(torch_import_error() is not None, reason="needs PyTorch")


@pytest.mark.slow
@needs_torch
def test_brace_fold_models_are_reused_when_trained_on_the_same_data(tmp_path, monkeypatch):
    from mhad_ext.evaluation.cross_subject import cross_subject_brace
    from mhad_ext.methods import ours_denoiser

    monkeypatch.setitem(ours_denoiser.DEFAULTS, "epochs", 2)     # a test's training
    vdir = noisy_dataset(tmp_path / "v", n=2, frames=60, sigma=150.0)
    models_dir = tmp_path / "models"
    logged = []
    first = cross_subject_brace(open_dataset(vdir), model_dir=models_dir, log=logged.append)
    assert sorted(p.name for p in models_dir.iterdir()) == ["brace_heldout_S01.pt",
                                                           "brace_heldout_S02.pt"]
    assert sum(ln.startswith("training BRACE for subject") for ln in logged) == 2
    logged.clear()
    again = cross_subject_brace(open_dataset(vdir), model_dir=models_dir, log=logged.append)
    assert logged == [f"reusing {models_dir / f'brace_heldout_S0{s}.pt'}: same training data "
                      "and settings" for s in (1, 2)]
    for s in (1, 2):
        a, b = first[s].net.state_dict(), again[s].net.state_dict()
        assert all((a[k] == b[k]).all() for k in a)
        assert first[s].meta["training"]["held_out_subject"] == s
        assert [u["id"] for u in again[s].meta["trained_on"]] == [f"S0{3 - s}_A01_R01"]
    logged.clear()                                                # other data: retrained
    vdir2 = noisy_dataset(tmp_path / "v2", n=2, frames=60, sigma=150.0, seed=1)
    cross_subject_brace(open_dataset(vdir2), model_dir=models_dir, log=logged.append)
    assert [ln.split(":")[0] for ln in logged if ln.startswith("retraining")] == \
        ["retraining brace_heldout_S01.pt", "retraining brace_heldout_S02.pt"]
    assert "sequences" in logged[0]                              # it says what differs
    logged.clear()
    monkeypatch.setitem(ours_denoiser.DEFAULTS, "epochs", 3)     # other settings: retrained
    cross_subject_brace(open_dataset(vdir2), model_dir=models_dir, log=logged.append)
    assert sum(ln.startswith("retraining") and "denoiser" in ln for ln in logged) == 2


@pytest.mark.slow
@needs_torch
def test_cross_subject_evaluate_in_a_log_shows_each_fold_model_s_epochs(tmp_path):
    """``evaluate --cross-subject`` with its output in a log (not a terminal): a progress line
    per fold model, the autoencoder's epochs and BRACE's, and the models are saved to reuse."""
    vdir = noisy_dataset(tmp_path / "v", n=2, frames=60, sigma=150.0)
    code = ("import sys\nfrom mhad_ext.methods import ours_denoiser\n"
            "ours_denoiser.DEFAULTS['epochs'] = 2\nfrom mhad_ext.cli import main\n"
            "sys.exit(main(sys.argv[1:]))\n")
    r = subprocess.run([sys.executable, "-c", code, "evaluate", str(vdir), "--cross-subject",
                        "--methods", "raw,ae,brace", "--ae-epochs", "2", "--ae-window", "20",
                        "--out", str(tmp_path / "e")], capture_output=True, text=True,
                       env=_env(tmp_path), timeout=600)
    assert r.returncode == 0, r.stderr
    for s in ("S01", "S02"):
        assert f"autoencoder for {s}: 2/2 epoch (100 %)" in r.stderr, r.stderr
        assert f"BRACE for {s}: 2/2 epoch (100 %)" in r.stderr, r.stderr
        assert (tmp_path / "e" / "models" / f"brace_heldout_{s}.pt").is_file()


@needs_torch
def test_enhanced_attrs_record_what_brace_was_trained_on_and_whether_in_sample(tmp_path,
                                                                              capsys):
    from mhad_ext.cli import main

    camera = {"camera_centre_mm": [0.0, 1000.0, 3000.0]}
    train = noisy_dataset(tmp_path / "train", n=1, frames=60, sigma=150.0,       # S01 only
                          attrs=camera)
    model = tmp_path / "brace.pt"
    assert main(["train-brace", "--train", str(train), "--out", str(model), "--epochs", "2"]) == 0
    both = noisy_dataset(tmp_path / "both", n=2, frames=60, sigma=150.0,        # S01, S02
                         attrs=camera)
    assert main(["enhance", str(both), "--method", "brace", "--brace-model", str(model),
                 "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    capsys.readouterr()
    ds = open_dataset(tmp_path / "o" / "mhad_test_brace" / "1.0.0")
    got = {s.id: s.attrs["enhanced"]["models_trained_on"]["brace"] for s in ds}
    assert got["S01_A01_R01"] == {"datasets": ["mhad_test 1.0.0"], "sequences": 1,
                                  "in_sample": True}           # the very sequence it trained on
    assert got["S02_A01_R01"]["in_sample"] is False


@pytest.mark.slow
@needs_torch
def test_the_report_says_when_the_given_autoencoder_is_in_sample(tmp_path):
    from mhad_ext.evaluation import evaluate_dataset
    from mhad_ext.methods.ae_train import train_autoencoder
    from mhad_ext.methods.ae_windows import windows_from_shards

    vdir = noisy_dataset(tmp_path / "v", n=2, frames=60)
    windows, used = windows_from_shards([vdir], skeleton="mhad16", window=20, step=20)
    model = train_autoencoder(windows, "mhad16", epochs=1, batch_size=4, alpha_l1=0.01, seed=0,
                              fingerprints=used, progress=False)
    evaluate_dataset(vdir, methods=["raw", "ae"], models={"ae": model},
                     out_dir=tmp_path / "rep", log=lambda *a: None)
    report = (tmp_path / "rep" / "report.md").read_text()
    assert "**The autoencoder given (--model) was trained on 2 of the 2 evaluated sequences**" \
        in report
    other = noisy_dataset(tmp_path / "w", n=1, frames=60, seed=5)
    windows, used = windows_from_shards([other], skeleton="mhad16", window=20, step=20)
    used = [{**u, "dataset": "another 1.0.0 (published)"} for u in used]   # not these data
    model = train_autoencoder(windows, "mhad16", epochs=1, batch_size=4, alpha_l1=0.01, seed=0,
                              fingerprints=used, progress=False)
    evaluate_dataset(vdir, methods=["raw", "ae"], models={"ae": model},
                     out_dir=tmp_path / "rep2", log=lambda *a: None)
    assert "In-sample autoencoder" not in (tmp_path / "rep2" / "report.md").read_text()
