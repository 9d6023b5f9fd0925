"""The README's command blocks, run verbatim (issue 26 #2), so the README cannot drift from the tools.

Every ```sh block in README.md carries a marker on the line before it:

- ``<!-- readme-test: run -->``: run here, verbatim, with ``bash -e`` in a scratch copy of the
  project's top level (the project's own ``.venv``), and must exit 0;
- ``<!-- readme-test: slow -->``: the same, marked ``slow`` (``.ci/run`` runs it after the suite);
  the quick start runs in a fresh copy of the tree with its own install, as a newcomer's would;
- ``<!-- readme-test: ci -->``: the test command itself: ``.ci/run`` reads it from here and runs it;
- ``<!-- readme-test: skip: REASON -->``: needs hardware or root (a kernel module, a real can0): the
  test is skipped with the reason printed.

A block without a marker is a failure: a new command cannot escape the check.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MARK = re.compile(r"^<!-- readme-test: (run|slow|ci|skip: (?P<reason>.+?)) -->$")


def blocks(text: str) -> list[tuple[int, str, str, str]]:
    """(line number, kind, reason, body) of every ```sh block, kind '' when it has no marker."""
    lines = text.splitlines()
    out = []
    i = 0
    while i < len(lines):
        if lines[i].strip() == "```sh":
            j = i + 1
            while j < len(lines) and lines[j].strip() != "```":
                j += 1
            k = i - 1
            while k >= 0 and not lines[k].strip():
                k -= 1
            m = MARK.match(lines[k].strip()) if k >= 0 else None
            kind = "" if m is None else m.group(1).split(":")[0]
            out.append((i + 1, kind, (m.group("reason") or "") if m else "", "\n".join(lines[i + 1:j])))
            i = j
        i += 1
    return out


README = (ROOT / "README.md").read_text(encoding="utf-8")
BLOCKS = blocks(README)


def test_every_sh_block_is_marked_and_the_test_command_is_what_ci_runs():
    unmarked = [n for n, kind, _, _ in BLOCKS if not kind]
    assert not unmarked, f"README.md lines {unmarked}: a ```sh block without a readme-test marker"
    ci = [body for _, kind, _, body in BLOCKS if kind == "ci"]
    assert len(ci) == 1 and "pytest" in ci[0]
    assert "readme-test: ci" in (ROOT / ".ci" / "run").read_text(), ".ci/run must read the test command from README"


def test_the_marker_parser_sees_an_unmarked_block():
    """The check above could fail: a block with no marker (or a misspelt one) is reported."""
    got = blocks("text\n\n```sh\necho a\n```\n<!-- readme-test: run -->\n```sh\necho b\n```\n"
                 "<!-- readme-test: skipp -->\n```sh\necho c\n```\n")
    assert [(k, b) for _, k, _, b in got] == [("", "echo a"), ("run", "echo b"), ("", "echo c")]


def _scratch(tmp_path: Path) -> Path:
    """A directory that looks like the project's top level (links to it) with its own out/, so the
    blocks write nowhere in the tree; ``.venv`` is the environment running these tests."""
    venv = ROOT / ".venv"
    if not (venv / "bin" / "python").exists() or Path(sys.prefix).resolve() != venv.resolve():
        if sys.prefix == sys.base_prefix:
            pytest.skip("the README's commands use .venv/bin/...; these tests do not run in a virtual environment")
        venv = Path(sys.prefix)
    work = tmp_path / "proj"
    work.mkdir()
    for p in ROOT.iterdir():
        if p.name not in (".venv", "out", ".git") and not p.name.startswith(".pytest"):
            (work / p.name).symlink_to(p)
    (work / ".venv").symlink_to(venv)
    return work


def _run(body: str, cwd: Path, timeout: float) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    env["MPLBACKEND"] = "Agg"
    return subprocess.run(["bash", "-e", "-o", "pipefail", "-c", body], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=env)


@pytest.mark.parametrize("line,kind,reason,body", [b for b in BLOCKS if b[1] in ("run", "skip")],
                         ids=[f"line{b[0]}" for b in BLOCKS if b[1] in ("run", "skip")])
def test_readme_block_runs_verbatim(line, kind, reason, body, tmp_path):
    if kind == "skip":
        pytest.skip(f"README.md line {line}: {reason}")
    r = _run(body, _scratch(tmp_path), timeout=600)
    assert r.returncode == 0, f"README.md line {line}:\n{body}\nexit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"


@pytest.mark.slow
@pytest.mark.parametrize("line,body", [(b[0], b[3]) for b in BLOCKS if b[1] == "slow"],
                         ids=[f"line{b[0]}" for b in BLOCKS if b[1] == "slow"])
def test_readme_slow_block_runs_verbatim_in_a_fresh_copy(line, body, tmp_path):
    """The quick start as a newcomer runs it: a copy of the tracked tree, no .venv, its own install."""
    work = tmp_path / "clone"
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for name in files.decode().split("\0"):
        if name and (ROOT / name).is_file():
            (work / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, work / name)
    r = _run(body, work, timeout=1800)
    assert r.returncode == 0, f"README.md line {line}:\n{body}\nexit {r.returncode}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
