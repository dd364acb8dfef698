"""Every ```python and ```sh block of the docs runs as written, against a real server.

The markdown files are README.md, docs/ (recursively) and the client's own
README.md. Each file gets one fresh server over a temporary store and one
temporary working directory, a copy of the checkout's files, so that a block
runs as at the root of a fresh clone (``python examples/...`` works, and what
a block writes stays in the copy). Its blocks run in order, each in a process
of its own (so each must be self-contained), with ``ACTION_PRIORS_SERVER`` set
to that server and the server binary on ``PATH`` as ``action-priors``, before
the interpreter running this test as ``python``. Python
blocks run with this interpreter; sh blocks with ``bash -e -o pipefail``. A
block whose info string says ``notest`` (```sh notest) is skipped. Tests are
named by file and line: ``test_the_block_runs_as_written[README.md:72]``.

A failing block's traceback or bash error points at its lines of the
markdown file: the code is padded to start at its own line. An install
(``pip install -e clients/python``) must be ``notest``: it would point this
interpreter's package at the copy, which is removed afterwards.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, replace
from pathlib import Path

import pytest
from conftest import REPO_ROOT, server_binary
from markdown_it import MarkdownIt

from action_priors.local import local_server

LANGUAGES = {"python": "python", "sh": "sh", "bash": "sh", "shell": "sh"}
"""The fence languages that run, and how: python, or sh (by bash)."""
SKIP = "notest"
"""The info-string word that marks a block that cannot run as written."""
TIMEOUT = 120
"""Seconds a block may take."""


@dataclass(frozen=True)
class Block:
    """A fenced code block of a markdown file."""

    path: Path
    line: int
    """The 1-based line of the opening fence."""
    language: str
    """``python`` or ``sh``."""
    skipped: bool
    code: str
    expected: str | None = None
    """What it prints, when an ``text`` block follows it (``...`` stands for any text)."""

    @property
    def name(self) -> str:
        path = self.path.relative_to(REPO_ROOT) if self.path.is_relative_to(REPO_ROOT) else self.path
        return f"{path}:{self.line}"


def code_blocks(path: Path) -> list[Block]:
    """The runnable blocks of a markdown file, in order (``notest`` ones marked skipped).

    A ```text block right after a runnable one (nothing but blank lines and
    an ``Output:`` line between them) is what that block prints.
    """
    lines = path.read_text().splitlines()
    blocks: list[Block] = []
    last_end = -1
    for token in MarkdownIt("commonmark").parse(path.read_text()):
        if token.type != "fence" or token.map is None:
            continue
        start, end = token.map
        language, *words = token.info.split() or [""]
        if language in LANGUAGES:
            blocks.append(Block(path, start + 1, LANGUAGES[language], SKIP in words, token.content))
            last_end = end
        elif language == "text" and blocks and last_end >= 0 and is_output_gap(lines[last_end:start]):
            blocks[-1] = replace(blocks[-1], expected=token.content)
            last_end = -1
    return blocks


def is_output_gap(lines: list[str]) -> bool:
    """Whether only blank lines and an ``Output:`` line separate a block from its output."""
    return all(line.strip() in ("", "Output:") for line in lines)


def output_matches(expected: str, printed: str) -> bool:
    """Whether ``printed`` is ``expected`` line by line, ``...`` matching any text
    (trailing white space ignored)."""
    want = [line.rstrip() for line in expected.rstrip().splitlines()]
    got = [line.rstrip() for line in printed.rstrip().splitlines()]
    if len(want) != len(got):
        return False
    return all(
        re.fullmatch(".*?".join(re.escape(part) for part in w.split("...")), g) is not None
        for w, g in zip(want, got)
    )


def markdown_files(root: Path) -> list[Path]:
    """README.md, every markdown file under docs/, and the Python client's README.md."""
    return [
        root / "README.md",
        *sorted((root / "docs").rglob("*.md")),
        root / "clients" / "python" / "README.md",
    ]


def run_block(block: Block, env: dict[str, str], cwd: Path) -> subprocess.CompletedProcess[str]:
    """Runs a block in its own process; its code starts at the block's first line."""
    padded = "\n" * block.line + block.code
    if block.language == "python":
        source = f"exec(compile({padded!r}, {str(block.path)!r}, 'exec'), {{'__name__': '__main__'}})"
        command = [sys.executable, "-c", source]
    else:
        command = ["bash", "--noprofile", "--norc", "-e", "-o", "pipefail", "-c", padded, block.name]
    return subprocess.run(
        command, cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT, check=False
    )


@dataclass(frozen=True)
class Document:
    """What a markdown file's blocks run with: its server's environment and directory."""

    path: Path
    env: dict[str, str]
    cwd: Path


def copy_checkout(destination: Path) -> None:
    """Copies the repository's files (tracked, and untracked but not ignored) to
    ``destination``, which then stands for the root of a fresh clone."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=REPO_ROOT, capture_output=True, check=True,
    ).stdout.decode()
    for name in filter(None, listed.split("\0")):
        source = REPO_ROOT / name
        if source.is_file():  # a file deleted but not yet committed is listed too
            (destination / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, destination / name)


@contextmanager
def document_for(path: Path) -> Iterator[Document]:
    """A fresh server, and a fresh copy of the checkout to work in, for the
    blocks of the markdown file ``path``."""
    with tempfile.TemporaryDirectory(prefix="docs-") as scratch:
        root = Path(scratch)
        (root / "bin").mkdir()
        (root / "bin" / "action-priors").symlink_to(server_binary().resolve())
        copy_checkout(root / "checkout")
        with local_server(server_binary(), root / "data") as address:
            env = dict(os.environ)
            env["ACTION_PRIORS_SERVER"] = address  # bare host:port, which the client and the CLI both read
            env["PATH"] = os.pathsep.join(
                [str(root / "bin"), str(Path(sys.executable).parent), env.get("PATH", "")]
            )
            yield Document(path, env, root / "checkout")


class Documents:
    """The document of the markdown file whose blocks run now. A file's blocks
    come one after another, so a block of another file stops the last one's
    server and starts its own."""

    def __init__(self) -> None:
        self._stack = ExitStack()
        self._current: Document | None = None

    def open(self, path: Path) -> Document:
        if self._current is None or self._current.path != path:
            self.close()
            self._current = self._stack.enter_context(document_for(path))
        return self._current

    def close(self) -> None:
        self._stack.close()
        self._current = None


@pytest.fixture(scope="module")
def documents() -> Iterator[Documents]:
    documents = Documents()
    try:
        yield documents
    finally:
        documents.close()


def parameters() -> list[object]:
    blocks = [block for path in markdown_files(REPO_ROOT) for block in code_blocks(path)]
    return [
        pytest.param(block, id=block.name, marks=[pytest.mark.skip(reason=SKIP)] * block.skipped)
        for block in blocks
    ]


@pytest.mark.parametrize("block", parameters())
def test_the_block_runs_as_written(documents: Documents, block: Block) -> None:
    document = documents.open(block.path)
    try:
        result = run_block(block, document.env, document.cwd)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the {block.language} block at {block.name} ran past {TIMEOUT} s", pytrace=False)
    if result.returncode != 0:
        pytest.fail(
            f"the {block.language} block at {block.name} exited {result.returncode}\n"
            f"--- stdout\n{result.stdout}--- stderr\n{result.stderr}",
            pytrace=False,
        )
    if block.expected is not None and not output_matches(block.expected, result.stdout):
        pytest.fail(
            f"the {block.language} block at {block.name} printed other than the text after it\n"
            f"--- shown\n{block.expected}--- printed\n{result.stdout}",
            pytrace=False,
        )


# The collector and runner themselves, on a scratch markdown file.

SCRATCH = """\
# Scratch

```python
print("first")
```

- In a list:

  ```sh
  echo listed
  ```

```sh notest
action-priors serve
```

```text
not code
```

~~~bash
false | true
~~~
"""


def test_blocks_are_found_in_order_with_their_lines_and_notest_marked(tmp_path: Path) -> None:
    path = tmp_path / "scratch.md"
    path.write_text(SCRATCH)

    blocks = code_blocks(path)

    assert [(b.line, b.language, b.skipped) for b in blocks] == [
        (3, "python", False),
        (9, "sh", False),
        (13, "sh", True),
        (21, "sh", False),
    ]
    assert blocks[1].code == "echo listed\n"


def test_a_failing_block_fails_and_points_at_its_line(tmp_path: Path) -> None:
    path = tmp_path / "scratch.md"
    path.write_text(SCRATCH)
    env = dict(os.environ)
    first, listed, _, piped = code_blocks(path)

    assert run_block(first, env, tmp_path).stdout == "first\n"
    assert run_block(listed, env, tmp_path).returncode == 0
    # pipefail: a failing command on the left of a pipe fails the block.
    assert run_block(piped, env, tmp_path).returncode != 0
    raising = Block(path, 40, "python", False, "x = 1\nraise SystemExit(x / 0)\n")
    result = run_block(raising, env, tmp_path)
    assert result.returncode != 0
    assert f'File "{path}", line 42' in result.stderr and "ZeroDivisionError" in result.stderr
    # -e: a failing command in the middle of a block fails it.
    middle = Block(path, 50, "sh", False, "true\nfalse\necho reached\n")
    result = run_block(middle, env, tmp_path)
    assert result.returncode != 0 and "reached" not in result.stdout


def test_the_blocks_of_a_file_share_its_server_and_directory_and_another_file_starts_afresh(
    tmp_path: Path,
) -> None:
    first, second = tmp_path / "first.md", tmp_path / "second.md"
    first.write_text(
        "```python\nfrom action_priors import Client\n"
        "Client().create_domain('shared', ['a', 'b'])\nopen('made.txt', 'w').close()\n```\n\n"
        "```sh\ntest -f made.txt && test -f clients/python/README.md\naction-priors --help > /dev/null\n"
        "python -c \"from action_priors import Client; Client().get_domain('shared')\"\n```\n"
    )
    second.write_text(
        "```python\nimport os\nfrom action_priors import Client\n"
        "assert Client().list_domains() == [] and not os.path.exists('made.txt')\n```\n"
    )
    documents = Documents()
    try:
        for path in (first, second):
            for block in code_blocks(path):
                document = documents.open(path)
                result = run_block(block, document.env, document.cwd)
                assert result.returncode == 0, (block.name, result.stderr)
    finally:
        documents.close()


def test_a_text_block_right_after_a_block_is_its_expected_output(tmp_path: Path) -> None:
    path = tmp_path / "scratch.md"
    path.write_text(
        "```python\nprint('a 1')\n```\n\nOutput:\n\n```text\na ...\n```\n\n"
        "```sh\necho b\n```\n\nSome prose first.\n\n```text\nnot its output\n```\n"
    )

    shown, unshown = code_blocks(path)

    assert shown.expected == "a ...\n" and unshown.expected is None


def test_printed_output_must_match_the_text_shown_line_by_line() -> None:
    assert output_matches("port ... open\nend\n", "port 50051 open\nend  \n\n")
    assert not output_matches("port ... open\n", "port 50051 closed\n")
    assert not output_matches("one line\n", "one line\nand another\n")
