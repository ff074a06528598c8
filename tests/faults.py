"""Fault injection for the tests of ``docs/faults.md``: a read-only folder and a script that stands in for a C
compiler (the compiler is injected through ``$CC``, never by patching ``subprocess``)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest


@contextmanager
def read_only_dir(path: Path) -> Iterator[Path]:
    """``path`` (a folder, with the files it holds) made read-only for this process: by its permissions, or,
    for root, whom permissions do not stop, as a read-only tmpfs mounted over it holding a copy of its files.
    Skips the test where neither is possible."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        mode = path.stat().st_mode
        path.chmod(0o555)
        try:
            yield path
        finally:
            path.chmod(mode)
        return
    saved = path.with_name(path.name + ".files")
    shutil.copytree(path, saved)
    if shutil.which("mount") is None or subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=32m", "tmpfs", str(path)], capture_output=True
    ).returncode != 0:
        pytest.skip("running as root without permission to mount a read-only tmpfs")
    try:
        shutil.copytree(saved, path, dirs_exist_ok=True)
        subprocess.run(["mount", "-o", "remount,ro", str(path)], check=True, capture_output=True)
        assert not os.access(path, os.W_OK)
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def fake_compiler(folder: Path, body: str, name: str = "fakecc") -> str:
    """An executable ``folder/name`` run as ``name OPT -fPIC -shared -x c SOURCE -o OUT -lm``: ``body`` is
    Python with ``out`` (the output path), ``source`` (the C file) and ``calls`` (a file that gets one line per
    call) defined."""
    path = folder / name
    calls = folder / f"{name}.calls"
    path.write_text(
        f"#!{sys.executable}\n"
        "import sys, time\n"
        "args = sys.argv[1:]\n"
        "out = args[args.index('-o') + 1]\n"
        "source = args[args.index('-x') + 2]\n"
        f"calls = {str(calls)!r}\n"
        "open(calls, 'a').write(out + '\\n')\n"
        f"{body}\n"
    )
    path.chmod(0o755)
    return str(path)


def compiler_calls(folder: Path, name: str = "fakecc") -> list[str]:
    """The outputs of every call of ``fake_compiler(folder, ..., name)`` so far."""
    calls = folder / f"{name}.calls"
    return calls.read_text().splitlines() if calls.is_file() else []
