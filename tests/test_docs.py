"""The docs run as written: every command and snippet of README.md, docs/*.md and
benchmarks/README.md, so that they cannot drift from the code.

What is read:
- fenced blocks: ```bash (shell lines) and ```python; every fenced block has a language, and
  ```text marks what is output, a listing or a tree (read by nobody);
- every ``sgn ...`` command, in a block or inline (`sgn eval --model`): its command exists and
  argparse takes its options (inline ones and lines that elide with ``...`` are not run);
- every ``python benchmarks/X.py ...`` command: the script takes its options (``--help``).

What runs: every block and line that no marker exempts, in a sandbox folder whose files stand for
the docs' placeholders, made from the tiny synthetic data and the session's trained and exported
sgn_tiny (tests/conftest.py): ``C`` (a config), ``K`` / ``K.pth`` (its checkpoint), ``model.pt2``
(its package), ``P`` (predictions of the val split), ``R`` (the data), ``pred/`` and ``gt/``
(a prediction and its ground truth, 000000.label), ``my_drive/predictions/`` (a sequence of
them) and ``data/nyuv2`` (synthetic rooms in the NYUv2 layout, their Kinect depth as
``depth_anything/`` maps). A block's lines run in order in
that folder: ``sgn`` lines in this process, a block with other shell lines as one bash script
(the venv's ``python`` and ``sgn`` first on PATH); python blocks in a fresh namespace there.

Markers: an HTML comment right above a block, ``<!-- not run: WHY -->``, exempts the whole
block, ``<!-- not run: "TEXT" WHY; "TEXT2" WHY2 -->`` the lines that contain TEXT (each TEXT
must match a line, so no marker outlives its line). WHY says what the line needs that the
sandbox has not: a real dataset, a GPU, the authors' checkpoint, minutes of compute, an
install. ``<!-- run by tests/...py -->`` says which test runs a block instead (it must exist).
"""

from __future__ import annotations

import contextlib
import importlib
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from tests.helpers import REPO

DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md")), REPO / "benchmarks" / "README.md"]
LANGUAGES = ("bash", "python", "text")
FENCE = re.compile(r"^(?P<indent>[ \t]*)```(?P<lang>[\w+-]*)[ \t]*\n(?P<body>.*?)^(?P=indent)```[ \t]*$", re.M | re.S)
MARKER = re.compile(r"<!--\s*(not run|run by)\s*:?\s*(.*?)\s*-->\s*$", re.S)
SHELL = set("|&;<>$`()")


@dataclass
class Block:
    doc: Path
    line: int  # 1-based line of the opening fence
    lang: str
    body: str
    skip_all: str | None = None  # why the whole block is not run
    skip_lines: dict[str, str] = field(default_factory=dict)  # text -> why
    run_by: str | None = None

    @property
    def where(self) -> str:
        return f"{self.doc.relative_to(REPO)}:{self.line}"


def blocks(doc: Path) -> list[Block]:
    text = doc.read_text()
    out = []
    for m in FENCE.finditer(text):
        body = "\n".join(line[len(m["indent"]):] for line in m["body"].splitlines())
        b = Block(doc, text.count("\n", 0, m.start()) + 1, m["lang"], body)
        before = text[:m.start()].rstrip()
        marker = MARKER.match(before[before.rfind("<!--"):]) if before.endswith("-->") else None
        if marker:
            kind, what = marker.group(1), " ".join(marker.group(2).split())
            if kind == "run by":
                b.run_by = what
            else:
                quoted = re.findall(r'"([^"]+)"\s*([^;"]*)', what)
                if quoted:
                    b.skip_lines = {t: w.strip(" ;") for t, w in quoted}
                else:
                    b.skip_all = what
        out.append(b)
    if doc.name == "README.md" and doc.parent == REPO and out and not (out[0].skip_all or out[0].run_by):
        # README starts with its two set-up commands, unmarked: .ci/run runs the second, and
        # tests/engine/test_demo.py the demo of the first (its --quick form)
        out[0].skip_all = "the set-up commands: what .ci/run runs"
    return out


ALL = [b for doc in DOCS for b in blocks(doc)]


def shell_lines(body: str) -> list[str]:
    """The logical lines of a shell block (continuations joined), without blank and comment lines."""
    joined = re.sub(r"\\\n\s*", " ", body)
    return [line.strip() for line in joined.splitlines() if line.strip() and not line.strip().startswith("#")]


def words(line: str) -> list[str]:
    return shlex.split(line, comments=True)


def sgn_commands(line: str) -> list[list[str]]:
    """The ``sgn ...`` invocations of a shell line (also after ``&&`` or as ``.venv/bin/sgn``)."""
    lexer = shlex.shlex(line, posix=True, punctuation_chars=True)
    lexer.whitespace_split = True
    lexer.commenters = "#"
    parts: list[list[str]] = [[]]
    for token in lexer:
        if token in ("&&", "||", ";", "|"):
            parts.append([])
        else:
            parts[-1].append(token)
    out = []
    for w in parts:
        if w and w[0] in ("sgn", ".venv/bin/sgn"):
            out.append(w[1:])
        elif "-m" in w[:-1] and w[w.index("-m") + 1] == "sgn":  # python -m sgn, torchrun ... -m sgn
            out.append(w[w.index("-m") + 2:])
    return out


def inline_commands(doc: Path) -> list[str]:
    """Inline code spans that are sgn or benchmark commands (outside fenced blocks)."""
    text = FENCE.sub("", doc.read_text())
    spans = re.findall(r"(?<!`)`([^`\n]+)`(?!`)", text)
    return [s for s in spans if s.startswith(("sgn ", "python benchmarks/"))]


# ----------------------------------------------------------------------------- parsing

def check_sgn_argv(argv: list[str], where: str) -> None:
    """The command exists and its options parse (``...`` elides the rest: options only)."""
    from sgn.cli import COMMANDS, CommandParser

    if not argv or argv[0].startswith("-"):  # `sgn --version`, `sgn -v train ...`
        argv = [a for a in argv if a not in ("-v", "--verbose", "--debug")]
        if not argv or argv[0] in ("--version", "-h", "--help"):
            return
    assert argv[0] in COMMANDS, f"{where}: `sgn {' '.join(argv)}`: no command {argv[0]!r}"
    parser = CommandParser(prog=f"sgn {argv[0]}")
    importlib.import_module(COMMANDS[argv[0]][0]).add_arguments(parser)
    rest = argv[1:]
    unknown = parser.unknown_option(rest)
    assert unknown is None, f"{where}: `sgn {' '.join(argv)}`: {unknown}"
    if "..." in rest or any(a in ("...", "…") for a in rest):
        return
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            parser.parse_args(rest)
        except SystemExit:
            pytest.fail(f"{where}: `sgn {' '.join(argv)}` does not parse: {err.getvalue().strip().splitlines()[-1]}")


def script_options(script: str) -> set[str]:
    """The options a benchmark script's --help lists."""
    proc = subprocess.run([sys.executable, str(REPO / script), "--help"], capture_output=True, text=True, cwd=REPO,
                          env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return set(re.findall(r"(?<![\w-])(--[a-z][\w-]*)", proc.stdout))


def test_every_fenced_block_has_a_language_and_markers_name_real_lines_and_tests():
    for b in ALL:
        assert b.lang in LANGUAGES, f"{b.where}: a fenced block without a language ({b.lang!r}): bash, python or text"
        if b.skip_all is not None:
            assert b.skip_all, f"{b.where}: `not run` without a reason"
        for text, why in b.skip_lines.items():
            assert why, f"{b.where}: `not run: \"{text}\"` without a reason"
            assert text in b.body, f"{b.where}: the marker names \"{text}\", which no line of the block holds"
        if b.run_by:
            path = REPO / b.run_by.split("::")[0].split()[0]
            assert path.is_file(), f"{b.where}: run by {b.run_by}, which does not exist"
            assert b.doc.name in path.read_text(), f"{b.where}: {path} does not read {b.doc.name}"


def test_every_sgn_command_in_the_docs_parses():
    seen = 0
    for b in ALL:
        if b.lang == "bash":
            for line in shell_lines(b.body):
                for argv in sgn_commands(line):
                    check_sgn_argv(argv, b.where)
                    seen += 1
    for doc in DOCS:
        for span in inline_commands(doc):
            if span.startswith("sgn ") and "<" not in span:  # `sgn <command> --help`: a pattern
                # `[--threads N]` optional, `--render / --html` two options
                argv = [w for w in shlex.split(span.replace("[", "").replace("]", "")) if w != "/"][1:]
                check_sgn_argv(argv + ["..."], f"{doc.relative_to(REPO)}: inline `{span}`")
                seen += 1
    assert seen > 60, seen


def test_every_benchmark_command_in_the_docs_takes_its_options():
    wanted: dict[str, set[str]] = {}
    for doc in DOCS:
        for span in inline_commands(doc):
            if span.startswith("python benchmarks/"):
                w = shlex.split(span)
                wanted.setdefault(w[1], set()).update(a.split("=")[0] for a in w[2:] if a.startswith("--"))
    assert wanted, "no benchmark command found"
    for script, options in sorted(wanted.items()):
        missing = options - script_options(script)
        assert not missing, f"{script} has no {sorted(missing)} (the docs use them)"


# ----------------------------------------------------------------------------- running

@pytest.fixture(scope="module")
def sandbox(exported, synthetic_root, tmp_path_factory):
    """The folder every runnable block runs in, holding the docs' placeholders (module docstring)."""
    return make_sandbox(tmp_path_factory.mktemp("docs"), exported["config"], exported["ckpt"], exported["pt2"],
                        synthetic_root)


def make_sandbox(box: Path, config: Path, ckpt: Path, pt2: Path, synthetic_root: Path) -> Path:
    from sgn.cli import main
    from sgn.data.synthetic_nyu import make_synthetic_nyu

    shutil.copy(config, box / "C")
    for name in ("K", "K.pth"):
        shutil.copy(ckpt, box / name)
    shutil.copy(pt2, box / "model.pt2")
    os.symlink(synthetic_root, box / "R")
    os.symlink(REPO / "examples", box / "examples")  # the C++ loader's source, as from the checkout's root
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["predict", "--config", str(box / "C"), "--checkpoint", str(box / "K"), "--split", "val",
                     "--out", str(box / "P"), "--no-progress", "--num-workers", "0"]) == 0
    seq = box / "P" / "sequences" / "08" / "predictions"
    voxels = synthetic_root / "dataset" / "sequences" / "08" / "voxels"
    (box / "pred").mkdir()
    (box / "gt").mkdir()
    shutil.copy(seq / "000000.label", box / "pred")
    for ext in ("label", "invalid"):
        shutil.copy(voxels / f"000000.{ext}", box / "gt")
    shutil.copytree(seq, box / "my_drive" / "predictions")
    nyu = box / "data" / "nyuv2"
    make_synthetic_nyu(nyu, {"train": 2, "test": 1}, seed=0, preset="tiny")
    import numpy as np

    from sgn.data.nyu_io import read_nyu_depth

    for png in nyu.glob("NYU*/NYU*_0000.png"):  # "your depth maps" (Depth Anything's in the paper): the Kinect's
        out = nyu / "depth_anything" / png.parent.name / f"{png.stem}.npy"
        out.parent.mkdir(parents=True, exist_ok=True)
        np.save(out, read_nyu_depth(png))
    return box


def run_sgn(argv: list[str], where: str) -> None:
    from sgn.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv + (["--no-progress"] * (not argv[0].startswith("-") and needs_no_progress(argv))))
    assert rc == 0, f"{where}: `sgn {' '.join(argv)}` failed ({rc}): {err.getvalue()[-2000:]}"


def needs_no_progress(argv: list[str]) -> bool:
    """Progress bars off where a command has them (the docs' lines as a user types them)."""
    from sgn.cli import COMMANDS, CommandParser

    parser = CommandParser(prog="sgn")
    importlib.import_module(COMMANDS[argv[0]][0]).add_arguments(parser)
    return "--no-progress" in parser.option_names and "--no-progress" not in argv


def runnable(b: Block) -> list[str]:
    return [line for line in shell_lines(b.body) if not any(t in line for t in b.skip_lines)
            and "..." not in words(line)]


RUN_DOCS = [d for d in DOCS if any(b.lang in ("bash", "python") and b.skip_all is None and b.run_by is None
                                    for b in blocks(d))]


@pytest.mark.parametrize("doc", RUN_DOCS, ids=[str(d.relative_to(REPO)) for d in RUN_DOCS])
def test_the_docs_run_as_written(doc, sandbox, monkeypatch):
    """A document's runnable blocks in order (a later one may read what an earlier one wrote)."""
    monkeypatch.chdir(sandbox)
    for block in blocks(doc):
        if block.lang not in ("bash", "python") or block.skip_all is not None or block.run_by is not None:
            continue
        run_block(block, sandbox)


def run_block(block: Block, sandbox: Path) -> None:
    if block.lang == "python":
        exec(compile(block.body, block.where, "exec"), {"__name__": "__docs__"})
        return
    lines = runnable(block)
    assert lines, f"{block.where}: nothing left to run: mark the whole block"
    if all(len(sgn_commands(line)) == 1 and not (set(line.split(" #")[0]) & SHELL) for line in lines):
        for line in lines:
            run_sgn(sgn_commands(line)[0], block.where)
        return
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    script = "set -euo pipefail\n" + "\n".join(lines) + "\n"
    proc = subprocess.run(["bash", "-c", script], cwd=sandbox, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{block.where}: failed ({proc.returncode}):\n{script}\n{proc.stderr[-3000:]}"


def test_the_readmes_demo_table_is_the_recorded_runs():
    """README's results table is benchmarks/results/demo_sgn_tiny.md's (what `sgn demo` wrote to
    demo_out/metrics.md), and its caption quotes that run's scene-class mIoU."""
    readme = (REPO / "README.md").read_text()
    table = readme.split("<!-- demo-table -->\n", 1)[1].split("<!-- /demo-table -->", 1)[0].strip()
    run = (REPO / "benchmarks" / "results" / "demo_sgn_tiny.md").read_text()
    assert table == run.split("\n\n", 1)[1].strip()
    row = next(r for r in table.splitlines() if "scene classes" in r)
    miou = row.strip("|").split("|")[-1].strip(" *")
    results = readme.split("## Results", 1)[1].split("\n## ", 1)[0]
    assert f"mIoU {miou} %" in results, (miou, results)
