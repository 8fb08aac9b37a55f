"""Shared fixtures: a session-wide default build, the toy pipeline, one torch thread.

Plain functions a test calls with its own arguments (``build_dataset``, ``make_toy``,
``shared_data``, ``make_seq`` ...) live in tests/helpers.py; fixtures, where a test only needs
the result, live here.
"""
import fcntl
import os
import pickle
import sys
from pathlib import Path

import pytest

pytest.register_assert_rewrite("helpers")   # its asserts explain a failure like a test's
from helpers import PLUGINS, REPO, build_dataset, make_toy  # noqa: E402

os.environ["PYTHONPATH"] = os.pathsep.join(
    [str(PLUGINS), str(REPO)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])


# The tests load pipelines through mhad_ext.pipeline.config as well as mhad_ext.load_pipeline:
# as their caller, hand the engine every built-in stage once (mhad_ext.stages.load_stages).
import mhad_ext.stages  # noqa: E402

mhad_ext.stages.load_stages()


# --- the run: workers, the quick loop ---------------------------------------------------------

MAX_WORKERS = 4
"""``-n auto`` (pyproject.toml's addopts): one pytest-xdist worker per usable core, at most this
many: each worker's peak is about 1.4 GB, and tests that start builds run two processes of their
own. ``PYTEST_XDIST_AUTO_NUM_WORKERS=N`` sets another count, ``-n 0`` runs in one process."""


def _cores() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def pytest_xdist_auto_num_workers(config):
    env = os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS")
    if env:
        return int(env)
    return max(1, min(MAX_WORKERS, _cores()))


def pytest_configure(config):
    """In a pytest-xdist worker, PyTorch gets the worker's share of the cores (one thread with
    two workers on two cores): with its default, a thread per core in every worker, the
    workers' threads spin waiting on each other, and the suite needs about a fifth more CPU.
    Tests that need a given count set it themselves (one_torch_thread)."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0") or 0)
    if workers > 1:
        try:
            import torch
        except ImportError:
            return
        torch.set_num_threads(max(1, _cores() // workers))


SLOW_FIXTURES = {"default_build", "default_out", "dask_scheduler"}
"""Fixtures that make every test using them ``slow``: the session's default build and its
report (about 20 s) and the Dask cluster, which the quick loop (``-m "not slow"``) never starts."""


FIRST = ("system/test_wheel.py", "system/")
"""The files that start first, in this order (pytest-xdist hands out whole files in collection
order, pyproject.toml): the whole-system tests hold the longest ones, and one of them started
last would keep one worker busy while the others idle. The wheel test (the longest) comes first:
it needs no default build, so it runs while another worker builds the one the others share."""


def _start_rank(item) -> int:
    path = item.path.as_posix()
    return next((i for i, part in enumerate(FIRST) if f"/tests/{part}" in path), len(FIRST))


def pytest_collection_modifyitems(config, items):
    for item in items:
        if SLOW_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
    items.sort(key=_start_rank)                                       # stable: else as found


# --- builds ------------------------------------------------------------------------------------

@pytest.fixture(scope="session")
def default_build(tmp_path_factory):
    """The default pipeline built once for the session on the embedded synthetic tree (as `make
    mhad-extended` does), with the evaluation report: (BuildResult, the lines it logged).
    Read it only: tests that change a build make their own.

    Under pytest-xdist the workers share one build: the first to get here builds it in the
    run's common temporary folder, the others wait on a lock and read what it wrote."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):       # one process: no one to share with
        return _build_default(tmp_path_factory.mktemp("default_build"))
    shared = tmp_path_factory.getbasetemp().parent / "default_build"
    shared.mkdir(exist_ok=True)
    done = shared / "result.pickle"
    with open(shared / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.is_file():
            built = _build_default(shared / "out")
            tmp = done.with_suffix(".tmp")
            tmp.write_bytes(pickle.dumps(built))
            os.replace(tmp, done)
    return pickle.loads(done.read_bytes())


def _build_default(out: Path):
    lines = []
    result = build_dataset(None, None, out, report=True, log=lines.append)
    assert result.ok, "\n".join(lines)
    return result, lines


# --- the toy pipeline (tests/plugins/toy_stages.py) --------------------------------------------

@pytest.fixture
def toy(tmp_path):
    """The toy pipeline toy_source -> toy_scale -> toy_shift on 6 sequences, not built yet."""
    return make_toy(tmp_path)


@pytest.fixture(scope="module")
def one_torch_thread():
    """One torch thread for a module's tests (``pytestmark = pytest.mark.usefixtures(
    "one_torch_thread")``): on a shared 2-core machine, two spinning threads per process slow
    tiny models down several times."""
    torch = pytest.importorskip("torch")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def tiny_ae_model():
    """The tiny MHAD16 autoencoder (helpers.TINY_AE) trained once for the session on the
    walking windows of tests/motions.py, with one torch thread (as the torch tests run; the
    thread count changes float rounding). Read it only: copy it before changing it."""
    torch = pytest.importorskip("torch", reason="PyTorch is the optional extra mhad-ext[enhance]")
    from helpers import TINY_AE
    from motions import walking_windows

    from mhad_ext.methods.ae_train import train_autoencoder

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return train_autoencoder(walking_windows(), "mhad16", **TINY_AE)
    finally:
        torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def default_out(default_build) -> Path:
    """The output root (``out/``) of the session's default build: copy it before changing it."""
    return Path(default_build[0].version_dir).parents[1]


@pytest.fixture(scope="session")
def dask_scheduler(tmp_path_factory):
    """The address (``tcp://127.0.0.1:PORT``) of a real Dask cluster on this machine, as a user
    runs one: a ``dask scheduler`` process and two ``dask worker`` processes (one thread each,
    no nanny), started once for the session and stopped after it."""
    import subprocess
    import time

    from dask.distributed import Client

    folder = tmp_path_factory.mktemp("dask")
    info = folder / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    log = open(folder / "cluster.log", "wb")
    procs = [subprocess.Popen(dask + ["scheduler", "--host", "127.0.0.1", "--port", "0",
                                      "--no-dashboard", "--scheduler-file", str(info)],
                              stdout=log, stderr=subprocess.STDOUT)]
    try:
        deadline = time.monotonic() + 120
        while not info.is_file() and time.monotonic() < deadline:
            assert procs[0].poll() is None, (folder / "cluster.log").read_text()
            time.sleep(0.2)
        for _ in range(2):
            procs.append(subprocess.Popen(dask + ["worker", "--scheduler-file", str(info),
                                                  "--nthreads", "1", "--no-nanny",
                                                  "--no-dashboard", "--memory-limit", "0"],
                                          stdout=log, stderr=subprocess.STDOUT))
        with Client(scheduler_file=str(info), timeout=60) as client:
            client.wait_for_workers(2, timeout=120)
            address = client.scheduler.address
        yield address
    finally:
        # the workers first, each gone before the scheduler is stopped: a worker whose
        # scheduler is gone spends 30 s trying to reach it before it exits
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        log.close()
