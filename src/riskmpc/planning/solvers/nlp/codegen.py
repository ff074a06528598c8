"""The C code cache of the NLPs: the generated code of a solver compiled to a shared library in the background
(a thread that runs the compiler as a separate process), cached on disk under a hash of the NLP and loaded by
later runs; the CasADi virtual machine solves until it is ready, or always when there is no C compiler.

Every library is sealed: its SHA-256 is written next to it (``NAME.so.sha256``) before the library is renamed
into place, and a library is loaded only if its seal matches (``check_library``). A library that is truncated,
corrupted, unsealed or that CasADi cannot load is deleted and rebuilt, with a WARNING (``discard_library``).
Two processes (or threads) compiling the same library take turns on a lock file (``NAME.lock``, ``flock``):
the second finds the first one's library and compiles nothing. A cache folder that cannot be written, a
missing or failing C compiler or a failing code generator leave the solver on the CasADi virtual machine,
with a WARNING naming the cause. ``docs/faults.md`` lists these faults and what the library does."""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from riskmpc.config import NlpSolverOptions, PlannerConfig, solver_options

__all__ = ["BackgroundCompile", "check_library", "codegen_cache_dir", "discard_library", "find_compiler",
           "seal_library", "seal_path"]

_log = logging.getLogger(__name__)  # the cache's events: a compilation started and ended at INFO, a failure at WARNING

# written by the compiling shell between the compiler and the rename: the digest of the new library, as a file
_SEAL = ("import hashlib, sys; d = hashlib.sha256(open(sys.argv[1], 'rb').read()).hexdigest(); "
         "open(sys.argv[2], 'w').write(d + '\\n')")


def codegen_cache_dir(cfg: PlannerConfig | None = None) -> Path:
    """Folder of the compiled NLPs: ``solver.codegen_dir``, else $RISKMPC_CACHE_DIR, else
    $XDG_CACHE_HOME/riskmpc/codegen (~/.cache/riskmpc/codegen)."""
    folder = None if cfg is None else solver_options(cfg, NlpSolverOptions).codegen_dir
    if folder:
        return Path(folder).expanduser()
    env = os.environ.get("RISKMPC_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "riskmpc" / "codegen"


def find_compiler() -> str | None:
    """The C compiler: $CC, else gcc, cc or clang on PATH; None if there is none."""
    for cc in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


# --------------------------------------------------------------------------- seals
def seal_path(lib: Path) -> Path:
    """Where the SHA-256 of the library ``lib`` is kept: ``lib`` + ``.sha256``."""
    return lib.with_name(lib.name + ".sha256")


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def seal_library(lib: Path) -> None:
    """Write the seal of ``lib`` (its SHA-256) atomically (a temporary file renamed over the old seal)."""
    seal = seal_path(lib)
    tmp = seal.with_name(f"{seal.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    tmp.write_text(_digest(lib) + "\n")
    os.replace(tmp, seal)


def check_library(lib: Path) -> str | None:
    """Why the library ``lib`` must not be loaded (no seal, a digest that differs: truncated or corrupted, an
    unreadable file), or None if its seal matches."""
    seal = seal_path(lib)
    try:
        want = seal.read_text().strip()
    except FileNotFoundError:
        return f"it has no checksum ({seal.name} missing: an interrupted build or an older riskmpc)"
    except OSError as exc:
        return f"its checksum {seal.name} cannot be read ({exc.strerror or exc})"
    try:
        got = _digest(lib)
    except OSError as exc:
        return f"it cannot be read ({exc.strerror or exc})"
    if got != want:
        return f"its SHA-256 differs from {seal.name} (truncated or corrupted, {lib.stat().st_size} bytes)"
    return None


def discard_library(lib: Path, reason: str, rebuild: bool = True) -> bool:
    """Delete a library that must not be used (and its seal), with a WARNING naming ``reason`` (and whether it
    will be ``rebuild``-t); returns whether it is gone (False: the cache folder is read-only and the library
    stays, unused)."""
    try:
        lib.unlink(missing_ok=True)
        seal_path(lib).unlink(missing_ok=True)
    except OSError as exc:
        _log.warning("compiled library %s not used: %s; it cannot be removed (%s), the solver stays interpreted",
                     lib, reason, exc.strerror or exc)
        return False
    _log.warning("compiled library %s deleted, %s: %s", lib,
                 "it will be rebuilt" if rebuild else "the solver stays interpreted", reason)
    return True


# --------------------------------------------------------------------------- compilation
class BackgroundCompile:
    """Compiles C source to the shared library ``target`` in a background thread. The compiler runs as a
    separate process in its own session, through a shell that seals the result (``seal_library``) and renames
    it into place atomically, so the library appears even if this process exits first. A lock file
    (``flock``, released by the system when its holder dies) keeps other processes and threads from
    compiling the same library at the same time: a second compilation waits, then finds the library and
    compiles nothing. The CasADi virtual machine keeps solving until the library is ready; ``error`` says why
    there is none (logged at WARNING)."""

    STALE_S = 3600.0

    def __init__(self, source: Callable[[], str], target: Path, compiler: str, opt: str = "-O2") -> None:
        """``source`` generates the C code (in the background thread too: building the compact NLP and its
        derivatives takes a few hundred milliseconds, of which the main thread only loses the GIL slices)."""
        self.target = target
        self.opt = opt
        self.error: str | None = None
        self.compiled_here = False  # whether this object ran the compiler (else another process had)
        self.done = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(source, compiler), daemon=True)
        _log.info("compiling %s in the background (%s %s)", target.name, compiler, opt)
        self._thread.start()

    @classmethod
    def cleanup(cls, folder: Path) -> None:
        """Remove temporary files and locks of compilations that are older than ``STALE_S``."""
        now = time.time()
        for pattern in ("*.c", "*.tmp", "*.lock"):
            for f in folder.glob(pattern):
                try:
                    if now - f.stat().st_mtime > cls.STALE_S:
                        f.unlink()
                except OSError:
                    pass

    def _lock(self, path: Path) -> int:
        """Open and lock ``path`` (waiting up to ``STALE_S`` for another holder); returns the descriptor."""
        import fcntl  # POSIX, as the compiling shell: imported here so that the planner imports everywhere

        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            _log.info("%s is being compiled by another process: waiting for it", self.target.name)
            deadline = time.monotonic() + self.STALE_S
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() > deadline:
                        os.close(fd)
                        raise TimeoutError("another process held the compilation lock for an hour") from None
                    time.sleep(0.2)
        except BaseException:
            os.close(fd)
            raise
        return fd

    def _run(self, source: Callable[[], str], compiler: str) -> None:
        stem = self.target.with_suffix("")
        fd: int | None = None
        try:
            self.target.parent.mkdir(parents=True, exist_ok=True)
            fd = self._lock(Path(f"{stem}.lock"))
            if self.target.is_file() and check_library(self.target) is None:
                return  # compiled by the process that held the lock
            tag = f"{os.getpid()}.{threading.get_ident()}"
            src = Path(f"{stem}.{tag}.c")
            tmp = Path(f"{stem}.{tag}.so.tmp")
            seal = seal_path(self.target)
            seal_tmp = Path(f"{seal}.{tag}.tmp")
            try:
                text = source()
            except Exception as exc:  # CasADi's code generator raises RuntimeError, anything else is a bug too
                self.error = f"code generation failed: {type(exc).__name__}: {exc}"
                return
            src.write_text(text)
            script = (
                '"$0" "$5" -fPIC -shared -x c "$1" -o "$2" -lm && "$6" -c "$7" "$2" "$8" && mv -f "$8" "$4" '
                '&& mv -f "$2" "$3"; st=$?; rm -f "$1" "$2" "$8"; exit $st'
            )
            self.compiled_here = True
            proc = subprocess.run(
                ["sh", "-c", script, compiler, str(src), str(tmp), str(self.target), str(seal), self.opt,
                 sys.executable, _SEAL, str(seal_tmp)],
                capture_output=True, text=True, timeout=self.STALE_S, start_new_session=True,
            )
            if proc.returncode != 0 or not self.target.exists():
                self.error = f"{compiler} failed (exit {proc.returncode}): {proc.stderr.strip()[:400]}"
        except (OSError, subprocess.SubprocessError) as exc:  # a read-only or full cache folder, a timeout
            self.error = f"compilation failed: {exc}"
        except Exception as exc:  # never leave the waiting solver without ``done``
            self.error = f"compilation failed: {type(exc).__name__}: {exc}"
        finally:
            if fd is not None:
                os.close(fd)  # releases the lock
            if self.error:
                _log.warning("%s not compiled, the solver stays interpreted: %s", self.target.name, self.error)
            elif self.compiled_here:
                _log.info("compiled %s into the cache", self.target.name)
            else:
                _log.info("%s was compiled by another process", self.target.name)
            self.done.set()
