"""Starting a server binary on this machine, for tests, examples and notebooks."""

from __future__ import annotations

import subprocess
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from pathlib import Path

__all__ = ["local_server"]


@contextmanager
def local_server(
    binary: str | Path,
    data_dir: str | Path | None = None,
    extra_args: Sequence[str] = (),
) -> Iterator[str]:
    """Runs ``binary serve`` on a free loopback port; yields its ``host:port``.

    The store lives in ``data_dir``, or in a temporary directory removed
    afterwards; ``extra_args`` go to ``serve`` after them (for instance
    ``("--tokens-file", path)``). Raises ``RuntimeError`` when the server
    does not start. On exit the server gets SIGTERM (a graceful shutdown that
    flushes the store), and SIGKILL if it has not stopped within 10 s.
    """
    with ExitStack() as stack:
        if data_dir is None:
            data_dir = stack.enter_context(tempfile.TemporaryDirectory(prefix="action-priors-"))
        process = subprocess.Popen(
            [str(binary), "serve", "--listen", "127.0.0.1:0", "--data-dir", str(data_dir),
             *extra_args],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        try:
            assert process.stdout is not None
            line = process.stdout.readline()
            if not line.startswith("listening on "):
                raise RuntimeError(f"{binary} did not start: {line!r}")
            yield line.removeprefix("listening on ").strip()
        finally:
            process.terminate()
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
