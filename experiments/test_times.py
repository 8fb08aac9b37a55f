"""How long the test suite takes: ``make test`` (every test) and the quick loop
(``-m "not slow"``), with the machine and its load.

    python experiments/test_times.py [--out experiments/results/test_times.json] [-- PYTEST ARGS]
    python experiments/test_times.py --quick [--peer DIR] [--out ...] [-- PYTEST ARGS]

By default it runs ``python -m pytest -q`` once with a JUnit report (pyproject.toml's addopts
spread it over pytest-xdist workers, one per core), records its wall time, its CPU time (user +
system of pytest and every process it waited for) and the load average before and after, then
runs the quick loop ``python -m pytest -q -m "not slow"`` the same way and records its wall and
CPU time: what a developer waits for, collection and the session fixtures included.

``--quick`` runs only the quick loop and writes experiments/results/test_times_quick.json.
``--peer DIR`` runs the same command at the same time in DIR, a source tree of another commit
(a ``git clone`` checked out at the commit before a change: tests/system/test_docs.py runs
``git ls-files``, which an unpacked ``git archive`` fails), so that both share one load:
the CPU-time ratio of the two is the figure to compare on a shared machine, where wall times
follow the load.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def collected(marker_expr: str | None) -> set[str]:
    """Node ids (``path::name[param]``) pytest collects, with ``-m marker_expr`` if given."""
    cmd = [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider"]
    if marker_expr:
        cmd += ["-m", marker_expr]
    out = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True).stdout
    return {ln.strip() for ln in out.splitlines() if "::" in ln}


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (the platform's processor string elsewhere)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor()
    found = re.search(r"^model name\s*:\s*(.+)$", text, re.M)
    return found.group(1).strip() if found else platform.processor()


def host() -> dict:
    """The machine: platform, CPU model and count, Python."""
    return {"platform": platform.platform(), "cpu_model": cpu_model(), "cpus": os.cpu_count(),
            "python": sys.version.split()[0]}


def start(tree: Path, pytest_args: list[str], basetemp: Path, log: Path) -> subprocess.Popen:
    """``python -m pytest -q -p no:cacheprovider`` started in the source tree ``tree`` (its own
    package first on the path, its own --basetemp), output into ``log``."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(tree)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])}
    basetemp.parent.mkdir(parents=True, exist_ok=True)        # pytest makes only the last part
    with open(log, "w") as out:
        return subprocess.Popen([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                                 f"--basetemp={basetemp}", *pytest_args], cwd=tree, env=env,
                                stdout=out, stderr=subprocess.STDOUT)


def finish(procs: dict[str, subprocess.Popen], t0: float, logs: dict[str, Path]) -> dict:
    """Wait for every process of ``procs`` as it ends: its wall time from ``t0``, its CPU time
    (user + system, the processes it waited for included), exit status and pytest's last line."""
    by_pid = {p.pid: k for k, p in procs.items()}
    runs = {}
    while by_pid:
        pid, status, usage = os.wait4(-1, 0)
        if pid not in by_pid:
            continue
        key = by_pid.pop(pid)
        procs[key].returncode = os.waitstatus_to_exitcode(status)
        lines = logs[key].read_text().strip().splitlines()
        runs[key] = {"wall_s": round(time.perf_counter() - t0, 1),
                     "cpu_s": round(usage.ru_utime + usage.ru_stime, 1),
                     "pytest_exit_status": procs[key].returncode,
                     "summary": lines[-1] if lines else ""}
    return runs


def quick(args) -> int:
    """The quick loop measured as a user runs it, with ``--peer`` at the same time."""
    trees = {"this": REPO}
    if args.peer:
        trees["peer"] = Path(args.peer).resolve()
    marker = ["-m", "not slow", *args.pytest_args]
    with tempfile.TemporaryDirectory() as tmp:
        load_before = os.getloadavg()
        t0 = time.perf_counter()
        logs = {k: Path(tmp) / f"{k}.log" for k in trees}
        procs = {k: start(t, marker, Path(tmp) / k / "basetemp", logs[k])
                 for k, t in trees.items()}
        runs = finish(procs, t0, logs)
        load_after = os.getloadavg()
    for k, t in trees.items():
        runs[k]["tree"] = str(t)
    result = {
        "measured_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "command": "python -m pytest -q -m \"not slow\"" + "".join(f" {a}" for a in args.pytest_args),
        "host": {**host(), "load_average_before": [round(v, 2) for v in load_before],
                 "load_average_after": [round(v, 2) for v in load_after],
                 "concurrent_runs": len(trees)},
        "quick_loop": runs["this"],
    }
    if "peer" in runs:
        result["peer_quick_loop"] = runs["peer"]
        result["cpu_ratio_this_to_peer"] = round(runs["this"]["cpu_s"] / runs["peer"]["cpu_s"], 3)
        result["wall_ratio_this_to_peer"] = round(runs["this"]["wall_s"] / runs["peer"]["wall_s"], 3)
    out = Path(args.out or REPO / "experiments" / "results" / "test_times_quick.json")
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    return max(r["pytest_exit_status"] for r in runs.values())


def junit_times(path: Path) -> dict[str, float]:
    """{node id: seconds} of a JUnit report (classname ``tests.test_x`` + name)."""
    times = {}
    for case in ET.parse(path).iter("testcase"):
        module = case.get("classname", "").replace(".", "/") + ".py"
        times[f"{module}::{case.get('name')}"] = float(case.get("time", 0))
    return times


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="the results file (default experiments/results/"
                                  "test_times.json, with --quick test_times_quick.json)")
    ap.add_argument("--quick", action="store_true", help="run the quick loop itself")
    ap.add_argument("--peer", help="with --quick: a source tree to run at the same time")
    ap.add_argument("pytest_args", nargs="*", help="more pytest arguments (after --)")
    args = ap.parse_args(argv)
    if args.peer and not args.quick:
        ap.error("--peer needs --quick")
    if args.quick:
        return quick(args)
    args.out = args.out or str(REPO / "experiments" / "results" / "test_times.json")
    quick_ids = collected("not slow")
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "junit.xml"
        load_before = os.getloadavg()
        t0 = time.perf_counter()
        r = subprocess.Popen([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                              f"--junitxml={report}", *args.pytest_args], cwd=REPO)
        _, status, usage = os.wait4(r.pid, 0)
        r.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        cpu = usage.ru_utime + usage.ru_stime
        load_after = os.getloadavg()
        times = junit_times(report)
        summary = ET.parse(report).getroot()
        suite = summary if summary.tag == "testsuite" else summary.find("testsuite")
        logs = {"quick": Path(tmp) / "quick.log"}
        t1 = time.perf_counter()
        quick_run = finish({"quick": start(REPO, ["-m", "not slow", *args.pytest_args],
                                           Path(tmp) / "quick" / "basetemp", logs["quick"])},
                           t1, logs)["quick"]
        load_end = os.getloadavg()
    result = {
        "measured_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "host": {**host(), "load_average_before": [round(v, 2) for v in load_before],
                 "load_average_after": [round(v, 2) for v in load_after]},
        "pytest_exit_status": r.returncode,
        "tests": int(suite.get("tests")), "failures": int(suite.get("failures")),
        "errors": int(suite.get("errors")), "skipped": int(suite.get("skipped")),
        "make_test_wall_s": round(wall, 1),
        "make_test_cpu_s": round(cpu, 1),
        "xdist_workers": xdist_workers(),
        "quick_loop_tests": len(quick_ids & set(times)),
        "quick_loop_wall_s": quick_run["wall_s"],
        "quick_loop_cpu_s": quick_run["cpu_s"],
        "quick_loop_exit_status": quick_run["pytest_exit_status"],
        "quick_loop_summary": quick_run["summary"],
        "load_average_after_quick_loop": [round(v, 2) for v in load_end],
        "slowest_s": dict(sorted(((k, round(t, 1)) for k, t in times.items()),
                                 key=lambda kv: -kv[1])[:10]),
    }
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    return r.returncode or quick_run["pytest_exit_status"]


def xdist_workers() -> int | None:
    """How many pytest-xdist workers ``-n auto`` starts here (tests/conftest.py's rule), or None
    when pytest-xdist is not installed."""
    import importlib.util

    if importlib.util.find_spec("xdist") is None:
        return None
    out = subprocess.run([sys.executable, "-c", "import sys; sys.path.insert(0, 'tests'); "
                          "import conftest; print(conftest.pytest_xdist_auto_num_workers(None))"],
                         cwd=REPO, capture_output=True, text=True)
    return int(out.stdout) if out.returncode == 0 and out.stdout.strip().isdigit() else None


if __name__ == "__main__":
    sys.exit(main())
