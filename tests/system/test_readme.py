"""The README works as written: its "Use" section's commands and Python run on the default build,
its synopsis names only options that exist, and the set-up says how to get `mhad_ext` on PATH.

The README is parsed here, so an edit of it is tested. Commands run in-process (`main(argv)`) in
a folder holding a copy of the default build as `out/`, as a user's checkout does after
`make mhad-extended`. Two changes keep this test short (the README's commands take about a
minute more): training runs 2 epochs instead of the README's 20, and `evaluate` runs the
methods FAST_METHODS (the autoencoder, a latent filter and BRACE included) instead of all,
because kf-a, tkf-a and tkf-a-bones optimise a latent code per frame (about 5 ms a frame each).
"""
from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys

import numpy as np
import pytest
from helpers import REPO

from mhad_ext.cli import build_parser, main

README = REPO / "README.md"
TEST_EPOCHS = "2"
FAST_METHODS = "raw,kf,tkf,ae,tkf-r,brace"
NEEDS_TORCH = ("train-ae", "train-brace", "--model", "--brace-model", "--cross-subject")


def section(title: str) -> str:
    """The text of README section ``## title`` (up to the next ``## ``)."""
    text = README.read_text()
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.S | re.M)
    assert m, f"README.md has no section '## {title}'"
    return m.group(1)


def blocks(text: str, lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", text, re.S | re.M)


def command_lines(block: str) -> list[list[str]]:
    """The ``mhad_ext ...`` commands of a shell block as argv lists (comments dropped, lines
    ending in a backslash joined with the next)."""
    joined = re.sub(r"\\\n\s*", " ", block)
    return [shlex.split(line, comments=True) for line in joined.splitlines()
            if line.startswith("mhad_ext ")]


def runnable_commands() -> list[list[str]]:
    return [argv for b in blocks(section("Use"), "sh") for argv in command_lines(b)]


def fast(argv: list[str]) -> list[str]:
    """``argv`` with its training epochs set to TEST_EPOCHS, and evaluate's methods to
    FAST_METHODS unless it names some."""
    out = list(argv)
    for i, a in enumerate(out[:-1]):
        if a in ("--epochs", "--ae-epochs"):
            out[i + 1] = TEST_EPOCHS
    if out[1] == "evaluate" and "--methods" not in out:
        out += ["--methods", FAST_METHODS]
    return out


def test_the_readme_shows_runnable_commands_and_python():
    commands = runnable_commands()
    names = [argv[1] for argv in commands]
    for wanted in ("build", "status", "info", "card", "train-ae", "evaluate"):
        assert wanted in names, f"the README's Use section runs no `mhad_ext {wanted}`"
    assert any("--cross-subject" in argv for argv in commands)
    assert blocks(section("Use"), "python"), "the README's Use section has no Python"


@pytest.fixture(scope="module")
def checkout(default_out, tmp_path_factory):
    """A folder with a copy of the default build as ``out/``."""
    root = tmp_path_factory.mktemp("readme")
    shutil.copytree(default_out, root / "out")
    return root


def require_torch(reason: str) -> None:
    """Skip without PyTorch, except in CI (``CI=true``, as .ci/run sets it): CI installs
    PyTorch, so a README test that needs it must run there, and fails if it is missing."""
    from mhad_ext.methods import torch_import_error

    if torch_import_error() is None:
        return
    if os.environ.get("CI", "").lower() in ("true", "1", "yes"):
        pytest.fail(f"{reason}, and CI=true: CI installs PyTorch (make install "
                    "TORCH_SPEC=torch==2.13.0), so this README test must run, not skip")
    pytest.skip(reason)


def test_require_torch_fails_in_ci_without_torch(monkeypatch):
    import mhad_ext.methods as enhance

    monkeypatch.setattr(enhance, "torch_import_error", lambda: ImportError("no torch"))
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI=true"):
        require_torch("needs PyTorch")
    monkeypatch.delenv("CI")
    with pytest.raises(pytest.skip.Exception):
        require_torch("needs PyTorch")


def test_the_torch_commands_say_they_need_the_pytorch_step_first():
    """The text just before the block that runs as written says it needs PyTorch, and how."""
    use = section("Use")
    block = next(b for b in blocks(use, "sh") if any(
        a in NEEDS_TORCH for argv in command_lines(b) for a in argv))
    before = use[:use.index("```sh\n" + block)].rstrip().rsplit("\n\n", 1)[-1]
    assert "PyTorch" in before and "TORCH_SPEC" in before, before


# in the README's order, in one process: a command reads what an earlier one wrote (brace.pt);
# pytest-xdist runs a file's tests on one worker in their order (--dist loadfile, pyproject.toml)
@pytest.mark.parametrize("argv", runnable_commands(), ids=lambda a: " ".join(a[1:4]))
def test_readme_command_runs_as_written(argv, checkout, monkeypatch, capsys):
    if any(a in NEEDS_TORCH for a in argv):
        require_torch("needs PyTorch (mhad-ext[enhance])")
    monkeypatch.chdir(checkout)
    for var in ("MHAD_ROOT", "MHAD_EXT_OUT"):
        monkeypatch.delenv(var, raising=False)
    rc = main(fast(argv)[1:])
    out, err = capsys.readouterr()
    assert rc == 0, f"`{shlex.join(argv)}` exited {rc}:\n{out}\n{err}"
    if argv[1] in ("build", "status"):      # the default build is up to date as it stands
        assert "up-to-date" in out or "skipped 6 (up to date)" in out, out
        assert not re.search(r"\d+ (stale|missing|failed)", out), out


def _needs_torch(code: str) -> bool:
    """A README block that imports PyTorch (the README says it needs it)."""
    return re.search(r"^\s*(from|import) (torch|mhad_ext\.torch)\b", code, re.M) is not None


def _run_use_blocks(checkout, monkeypatch, with_torch: bool) -> dict:
    monkeypatch.chdir(checkout)
    ns: dict = {}                        # one namespace: later blocks build on earlier ones
    for code in blocks(section("Use"), "python"):
        if with_torch or not _needs_torch(code):
            exec(compile(code, "README.md", "exec"), ns)
    return ns


def test_readme_python_runs_and_yields_windows(checkout, monkeypatch):
    """The Use section's Python, without the blocks that need PyTorch (a plain `make test`
    has none); those run in the next test."""
    ns = _run_use_blocks(checkout, monkeypatch, with_torch=False)
    # the loop `for window in ds.windows(240, step=120)` ran at least once
    assert "window" in ns, "ds.windows(...) of the README yields no window on the default build"
    assert ns["window"].shape == (240, 16, 3) and ns["window"].dtype == np.float32
    # every 240-frame window of every take (the takes are 5–30 s, so the short ones hold none)
    frames = [len(seq.time_s) for seq in ns["ds"]]
    assert sum(1 for _ in ns["ds"].windows(240, step=120)) == sum(
        (n - 240) // 120 + 1 for n in frames if n >= 240) >= 3


def test_readme_pytorch_block_runs_and_batches_windows(checkout, monkeypatch):
    require_torch("the README's PyTorch block needs the [enhance] extra")
    ns = _run_use_blocks(checkout, monkeypatch, with_torch=True)
    assert sum(_needs_torch(c) for c in blocks(section("Use"), "python")) >= 1
    assert tuple(ns["batch"]["positions"].shape) == (8, 30, 16, 3)
    assert tuple(ns["batch"]["positions_mask"].shape) == (8, 30, 16)


def test_the_synopsis_names_existing_commands_and_options():
    """Every ``mhad_ext CMD ... --option`` of the Use section's synopsis exists in the CLI."""
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    synopsis = "\n".join(blocks(section("Use"), "text"))
    assert synopsis
    for chunk in re.split(r"^(?=mhad_ext )", synopsis, flags=re.M):
        if not chunk.startswith("mhad_ext "):
            continue
        cmd = chunk.split()[1]
        assert cmd in sub.choices, f"the README shows `mhad_ext {cmd}`, which does not exist"
        known = {o for a in sub.choices[cmd].add_deferred_arguments()._actions
                 for o in a.option_strings}
        code = "\n".join(line.split("#")[0] for line in chunk.splitlines())
        for opt in re.findall(r"(?<![\w-])--[a-z][a-z-]*", code):
            assert opt in known, f"the README shows `mhad_ext {cmd} {opt}`, which does not exist"


def test_setup_says_how_to_put_mhad_ext_on_the_path():
    setup = section("Set up")
    assert ". .venv/bin/activate" in setup
    assert re.search(r"^VENV\s*\?=\s*\.venv$", (REPO / "Makefile").read_text(), re.M)


def test_make_and_the_cli_share_one_cache(tmp_path):
    """With MHAD_EXT_CACHE unset, `make` and a plain `mhad_ext build` use the same cache."""
    make = shutil.which("make") or pytest.skip("make is not installed")
    env = {k: v for k, v in os.environ.items() if k not in ("MHAD_EXT_CACHE", "XDG_CACHE_HOME")}
    env["HOME"] = str(tmp_path / "home")
    got = subprocess.run([make, "-s", "-C", str(REPO), "print-cache", f"PY={sys.executable}"],
                         env=env, capture_output=True, text=True)
    assert got.returncode == 0, got.stderr
    cli = subprocess.run([sys.executable, "-c", "from mhad_ext.synth.tree import cache_root; "
                          "print(cache_root())"], env=env, capture_output=True, text=True)
    assert got.stdout.strip() == cli.stdout.strip() == str(tmp_path / "home" / ".cache" /
                                                           "mhad_ext")
    env["MHAD_EXT_CACHE"] = str(tmp_path / "mine")            # and both honour the override
    got = subprocess.run([make, "-s", "-C", str(REPO), "print-cache", f"PY={sys.executable}"],
                         env=env, capture_output=True, text=True)
    assert got.stdout.strip() == str(tmp_path / "mine")


def test_license_is_an_spdx_string_the_build_backend_supports():
    try:
        import tomllib
    except ImportError:                                       # Python 3.10
        import tomli as tomllib
    project = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert project["project"]["license"] == "BSD-2-Clause"    # not the deprecated table
    requires = project["build-system"]["requires"]
    floor = [r for r in requires if r.startswith("setuptools")]
    # setuptools reads an SPDX license string (PEP 639) from 77.0 on
    assert floor and int(re.search(r">=\s*(\d+)", floor[0]).group(1)) >= 77


def test_git_ignores_what_the_readme_commands_write():
    """Every ``--out`` of the README's commands (and the checkpoint beside a model) is in
    .gitignore, as git itself reads it (``git check-ignore``)."""
    git = shutil.which("git") or pytest.skip("git is not installed")
    if subprocess.run([git, "-C", str(REPO), "rev-parse"], capture_output=True).returncode:
        pytest.skip("not a git checkout")
    readme = README.read_text()
    argvs = [argv for b in blocks(readme, "sh") for argv in command_lines(b)]
    outs = {argv[i + 1] for argv in argvs for i, a in enumerate(argv[:-1])
            if a == "--out" and not argv[i + 1].startswith(("/", "$"))}
    outs |= {f"{argv[i + 1]}.ckpt" for argv in argvs if argv[1] == "train-ae"   # if killed
             for i, a in enumerate(argv[:-1]) if a == "--out"}
    assert {"m.pt", "eval-ae", "export/"} <= outs, outs
    for out in sorted(outs):
        r = subprocess.run([git, "-C", str(REPO), "check-ignore", "-q", "--no-index", out])
        assert r.returncode == 0, f"git does not ignore {out}, which the README writes"


def test_the_readme_lists_every_registered_method():
    from mhad_ext.methods.registry import METHODS

    text = section("Baselines and evaluation")
    missing = [n for n in METHODS if f"| `{n}` |" not in text]
    assert not missing, f"the README's method table lacks {missing}"
