"""Faults of the files the library reads and writes (``docs/faults.md``): the compiled-code cache of the NLPs
(damaged, unsealed or unloadable libraries, a read-only folder, a missing or failing compiler or code
generator, two processes compiling one library), model checkpoints and weights files, ETH/UCY data files.
Each fault degrades cleanly: a WARNING and the interpreted solver, or a ValueError naming the file."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import threading
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from riskmpc.planning.solvers import cold_guess
from riskmpc.planning.solvers.interior_point import FatropSolver
from riskmpc.planning.solvers.nlp import codegen, stage
from riskmpc.planning.solvers.nlp.codegen import (
    BackgroundCompile,
    check_library,
    discard_library,
    find_compiler,
    seal_path,
)
from tests.faults import compiler_calls, fake_compiler, read_only_dir
from tests.helpers import paper_planner_config, problem

C_SOURCE = "int answer(void) { return 42; }\n"
REPO = Path(__file__).resolve().parents[1]


def _warnings(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name.startswith("riskmpc") and r.levelno == logging.WARNING]


def _compile(target: Path, cc: str, source: str = C_SOURCE) -> BackgroundCompile:
    job = BackgroundCompile(lambda: source, target, cc)
    assert job.done.wait(120)
    return job


def _leftovers(folder: Path) -> list[str]:
    """Temporary files of compilations (sources, unrenamed libraries and seals)."""
    return sorted(p.name for p in folder.iterdir() if p.suffix in (".c", ".tmp"))


# --------------------------------------------------------------------------- the compiled-code cache
def test_a_library_is_sealed_and_a_damaged_one_is_detected(tmp_path, caplog):
    cc = find_compiler()
    if cc is None:
        pytest.skip("no C compiler")
    lib = tmp_path / "lib.so"
    job = _compile(lib, cc)
    assert job.error is None and job.compiled_here and lib.is_file() and seal_path(lib).is_file()
    assert check_library(lib) is None and _leftovers(tmp_path) == []
    good = lib.read_bytes()
    lib.write_bytes(good[: len(good) // 2])  # truncated
    assert "truncated or corrupted" in (check_library(lib) or "")
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0xFF  # corrupted, same size
    lib.write_bytes(bytes(flipped))
    assert "truncated or corrupted" in (check_library(lib) or "")
    lib.write_bytes(good)
    assert check_library(lib) is None
    seal_path(lib).unlink()
    assert "no checksum" in (check_library(lib) or "")
    with caplog.at_level(logging.WARNING, logger="riskmpc"):
        assert discard_library(lib, "a test")
    assert not lib.exists() and not seal_path(lib).exists()
    assert _warnings(caplog) == [f"compiled library {lib} deleted, it will be rebuilt: a test"]


def test_failing_compilers_and_code_generators_leave_a_warning_and_no_library(tmp_path, caplog):
    failing = fake_compiler(tmp_path, "sys.stderr.write('fakecc: internal compiler error\\n'); sys.exit(4)")
    half = fake_compiler(tmp_path, "open(out, 'wb').write(b'\\x7fELF'); sys.exit(1)", name="halfcc")
    with caplog.at_level(logging.WARNING, logger="riskmpc"):
        jobs = {
            "failing": _compile(tmp_path / "a.so", failing),
            "half": _compile(tmp_path / "b.so", half),  # wrote part of a library, then failed
            "missing": _compile(tmp_path / "c.so", str(tmp_path / "no-such-cc")),
        }
        for exc in (RuntimeError("CodeGenerator: unsupported operation"), KeyError("nlp_hess_l")):
            def source(exc: Exception = exc) -> str:
                raise exc
            job = BackgroundCompile(source, tmp_path / f"{type(exc).__name__}.so", failing)
            assert job.done.wait(60)
            jobs[type(exc).__name__] = job
    assert "exit 4" in (jobs["failing"].error or "") and "internal compiler error" in (jobs["failing"].error or "")
    assert "exit 1" in (jobs["half"].error or "")
    assert "exit 127" in (jobs["missing"].error or "")
    assert (jobs["RuntimeError"].error or "").startswith("code generation failed: RuntimeError: CodeGenerator")
    assert (jobs["KeyError"].error or "").startswith("code generation failed: KeyError")
    assert not list(tmp_path.glob("*.so")) and not list(tmp_path.glob("*.sha256")) and _leftovers(tmp_path) == []
    warnings = _warnings(caplog)
    assert len(warnings) == 5 and all("not compiled, the solver stays interpreted" in w for w in warnings)
    assert len(compiler_calls(tmp_path)) == 1  # the generator failures never ran the compiler


def test_a_read_only_cache_folder_gives_a_warning(tmp_path, caplog):
    cc = find_compiler() or fake_compiler(tmp_path, "open(out, 'wb').write(b'x')")
    with read_only_dir(tmp_path / "cache") as folder, caplog.at_level(logging.WARNING, logger="riskmpc"):
        job = _compile(folder / "lib.so", cc)
        assert job.error is not None and "lib.lock" in job.error and not (folder / "lib.so").exists()
    (warning,) = _warnings(caplog)
    assert warning.startswith("lib.so not compiled, the solver stays interpreted: compilation failed:")


@pytest.mark.slow
def test_two_processes_compiling_one_library_take_turns(tmp_path):
    """Two processes start the same compilation at once: one runs the (slow) compiler, the other waits for the
    lock, finds the sealed library and compiles nothing; both end without error, with the library in place."""
    cc = fake_compiler(tmp_path, "time.sleep(1.0); open(out, 'wb').write(b'library ' * 1000)")
    target = tmp_path / "cache" / "shared.so"
    script = (
        "import sys\n"
        "from pathlib import Path\n"
        "from riskmpc.planning.solvers.nlp.codegen import BackgroundCompile\n"
        "job = BackgroundCompile(lambda: 'int f(void) { return 1; }', Path(sys.argv[1]), sys.argv[2])\n"
        "assert job.done.wait(60)\n"
        "print(repr(job.error), job.compiled_here)\n"
    )
    env = {"PYTHONPATH": str(REPO / "src"), "PATH": "/usr/bin:/bin"}
    procs = [subprocess.Popen([sys.executable, "-c", script, str(target), cc], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for _ in range(2)]
    results = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), results
    outcomes = sorted(out.strip() for out, _ in results)
    assert outcomes == ["None False", "None True"]
    assert compiler_calls(tmp_path) and len(compiler_calls(tmp_path)) == 1
    assert check_library(target) is None and target.read_bytes() == b"library " * 1000
    # two threads of one process take turns the same way
    again = tmp_path / "cache" / "threads.so"
    jobs: list[BackgroundCompile] = []
    starters = [threading.Thread(target=lambda: jobs.append(BackgroundCompile(lambda: C_SOURCE, again, cc)))
                for _ in range(2)]
    for t in starters:
        t.start()
    for t in starters:
        t.join()
    assert all(j.done.wait(60) for j in jobs) and all(j.error is None for j in jobs)
    assert sorted(j.compiled_here for j in jobs) == [False, True] and len(compiler_calls(tmp_path)) == 2


def _small_cfg(cache: Path | None, **solver):
    """A small fatrop NLP (N_p = 4, one obstacle slot): seconds to build."""
    over = {"type": "fatrop", "max_solve_ms": 1e5, **solver}
    if cache is None:
        over["codegen"] = False
    else:
        over["codegen_dir"] = str(cache)
    return paper_planner_config({"solver": over, "prediction_horizon": 4})


def _solve(solver: FatropSolver, cfg) -> np.ndarray:
    _, data = problem(cfg, obstacles=1, static=1, seed=3)
    return solver.solve(data, cold_guess(data, cfg)).controls


@pytest.fixture(scope="module")
def reference_controls() -> np.ndarray:
    cfg = _small_cfg(None)
    return _solve(FatropSolver(cfg, obstacle_capacity=1, static_capacity=1), cfg)


def test_wait_until_compiled_builds_everything_a_step_would(reference_controls):
    """Right after construction (codegen off): the NLP of the capacities and a solver per iteration limit the
    time budget may pick are built; later solves and limit changes build nothing, with the same results."""
    from riskmpc.planning.solvers.nlp.budget import iteration_levels

    cfg = _small_cfg(None)
    s = FatropSolver(cfg, obstacle_capacity=1, static_capacity=1)
    assert s.wait_until_compiled() is False and s.builds == 1 and s.variant == "vm"
    nlp = s.nlps.current
    assert nlp is not None
    levels = iteration_levels(cfg.solver.max_iter)
    bound = set(nlp._bound)
    assert {k[1] for k in bound} == set(levels) and nlp.max_iter == cfg.solver.max_iter
    np.testing.assert_array_equal(_solve(s, cfg), reference_controls)
    for level in levels:
        nlp.set_max_iter(level)
    nlp.set_max_iter(cfg.solver.max_iter)
    assert set(nlp._bound) == bound and s.builds == 1
    np.testing.assert_array_equal(_solve(s, cfg), reference_controls)


def test_no_compiler_keeps_the_interpreted_solver_with_one_warning(tmp_path, caplog, monkeypatch,
                                                                   reference_controls):
    monkeypatch.setattr(stage, "find_compiler", lambda: None)  # the compiler finder, injected
    cfg = _small_cfg(tmp_path, codegen_after=0)
    with caplog.at_level(logging.WARNING, logger="riskmpc"):
        s = FatropSolver(cfg, obstacle_capacity=1, static_capacity=1)
        assert s.wait_until_compiled(timeout=60) is False
        for _ in range(3):
            np.testing.assert_array_equal(_solve(s, cfg), reference_controls)
    assert s.variant == "vm" and "no C compiler" in (s.codegen_error or "")
    assert _warnings(caplog) == ["solver fatrop not compiled: no C compiler found (set CC); using the CasADi "
                                 "virtual machine"]


def test_a_read_only_cache_keeps_the_interpreted_solver(tmp_path, caplog, reference_controls):
    cfg = _small_cfg(tmp_path / "cache", codegen_after=0)
    with read_only_dir(tmp_path / "cache"), caplog.at_level(logging.WARNING, logger="riskmpc"):
        s = FatropSolver(cfg, obstacle_capacity=1, static_capacity=1)
        assert s.wait_until_compiled(timeout=60) is False
        for _ in range(3):
            np.testing.assert_array_equal(_solve(s, cfg), reference_controls)
    assert s.variant == "vm" and "lock" in (s.codegen_error or "")
    (warning,) = _warnings(caplog)
    assert "not compiled, the solver stays interpreted" in warning


def test_an_unloadable_library_is_deleted_and_a_compiler_that_makes_them_is_given_up(tmp_path, caplog, monkeypatch,
                                                                                     reference_controls):
    """A sealed library that CasADi cannot load (here: what a broken compiler wrote) is deleted with a WARNING;
    when the solver's own compilation gives such a library, it stops compiling instead of looping."""
    garbage = fake_compiler(tmp_path, "open(out, 'wb').write(b'not a shared library')")
    monkeypatch.setenv("CC", garbage)
    cache = tmp_path / "cache"
    cfg = _small_cfg(cache, codegen_after=0)
    with caplog.at_level(logging.WARNING, logger="riskmpc"):
        s = FatropSolver(cfg, obstacle_capacity=1, static_capacity=1)
        assert s.wait_until_compiled(timeout=120) is False
        np.testing.assert_array_equal(_solve(s, cfg), reference_controls)
    assert s.variant == "vm" and "unusable" in (s.codegen_error or "") and len(compiler_calls(tmp_path)) == 1
    assert not list(cache.glob("*.so")) and not list(cache.glob("*.sha256"))
    (warning,) = _warnings(caplog)
    assert "deleted, the solver stays interpreted: CasADi cannot load it" in warning


def test_a_damaged_library_in_a_read_only_cache_is_refused_once(tmp_path, caplog, reference_controls):
    """The solver's library is in the cache but truncated, and the cache cannot be written: the library is
    refused with one WARNING (not re-read at every step) and the solver stays interpreted."""
    cache = tmp_path / "cache"
    cache.mkdir()
    cfg = _small_cfg(cache)
    s = FatropSolver(cfg, obstacle_capacity=1, static_capacity=1)
    lib = s.nlps.get(s._first_layout)._library(cache, "calls")
    lib.write_bytes(b"\x7fELF truncated")
    seal_path(lib).write_text("0" * 64 + "\n")
    with read_only_dir(cache), caplog.at_level(logging.WARNING, logger="riskmpc"):
        s = FatropSolver(cfg, obstacle_capacity=1, static_capacity=1)
        for _ in range(3):
            np.testing.assert_array_equal(_solve(s, cfg), reference_controls)
    assert s.variant == "vm"
    warnings = _warnings(caplog)
    assert len(warnings) == 1 and "cannot be removed" in warnings[0] and "truncated or corrupted" in warnings[0]


@pytest.mark.slow
def test_a_truncated_library_is_rebuilt_and_gives_the_same_solution(tmp_path, caplog, reference_controls):
    """A real compilation, right after construction (``wait_until_compiled``); the library truncated in the
    cache; a new solver deletes it with a WARNING, rebuilds it and solves as the interpreted solver does."""
    if find_compiler() is None:
        pytest.skip("no C compiler")
    cache = tmp_path / "cache"
    cfg = _small_cfg(cache)
    s = FatropSolver(cfg, obstacle_capacity=1, static_capacity=1)
    assert s.wait_until_compiled(timeout=600, fastest=False), s.codegen_error
    assert s.variant == "calls" and s.builds == 1
    np.testing.assert_allclose(_solve(s, cfg), reference_controls, atol=1e-6)
    (lib,) = cache.glob("*.so")
    # damaged at rest: a new file in its place (writing into a library a process has mapped would crash that
    # process with SIGBUS, whatever the library does; the cache itself only ever renames whole files)
    damaged = lib.with_name("damaged.tmp")
    damaged.write_bytes(lib.read_bytes()[:4096])
    os.replace(damaged, lib)
    with caplog.at_level(logging.WARNING, logger="riskmpc"):
        again = FatropSolver(cfg, obstacle_capacity=1, static_capacity=1)
        assert again.wait_until_compiled(timeout=600, fastest=False), again.codegen_error
    assert again.variant == "calls" and check_library(lib) is None
    np.testing.assert_allclose(_solve(again, cfg), reference_controls, atol=1e-6)
    (warning,) = _warnings(caplog)
    assert warning.startswith(f"compiled library {lib} deleted, it will be rebuilt") and "truncated" in warning


def test_codegen_module_keeps_no_mutable_state():
    """The cache is shared by processes through files only: the module holds no caches or registries."""
    mutable = {k: type(v).__name__ for k, v in vars(codegen).items()
               if not k.startswith("__") and isinstance(v, dict | list | set)}
    assert mutable == {}


# --------------------------------------------------------------------------- checkpoints and weights files
def _model():
    torch = pytest.importorskip("torch")
    from riskmpc.prediction.neural.models import TrajectoryModel

    torch.manual_seed(0)
    return TrajectoryModel("gru", 4, 3, hidden=8, displacement_scale=0.25)


def test_checkpoint_faults_name_the_file_and_the_fault(tmp_path):
    torch = pytest.importorskip("torch")
    from riskmpc.prediction.neural.checkpoint import load_checkpoint, save_checkpoint

    path = save_checkpoint(tmp_path / "m.pt", _model(), {"dt": 0.4})
    raw = path.read_bytes()
    cases = {}
    (tmp_path / "truncated.pt").write_bytes(raw[: len(raw) // 2])
    cases["truncated.pt"] = r"truncated\.pt is not a valid riskmpc model checkpoint \(torch\.load failed"
    (tmp_path / "foreign.pt").write_bytes(b"PK\x03\x04 a zip file of something else")
    cases["foreign.pt"] = r"foreign\.pt is not a valid riskmpc model checkpoint"
    np.save(tmp_path / "array.npy", np.zeros(3))
    (tmp_path / "array.pt").write_bytes((tmp_path / "array.npy").read_bytes())
    cases["array.pt"] = r"array\.pt is not a valid riskmpc model checkpoint"

    class Payload:  # pickled code: weights_only refuses to build it
        def __reduce__(self):
            return (print, ("pickled code ran",))

    torch.save({"format": "riskmpc-trajectory-model", "payload": Payload()}, tmp_path / "code.pt")
    cases["code.pt"] = r"code\.pt is not a valid riskmpc model checkpoint \(torch\.load failed: Weights only load"
    blob = torch.load(path, weights_only=True)
    blob["metadata"]["model"]["hidden"] = 16  # the weights are of hidden = 8
    torch.save(blob, tmp_path / "arch.pt")
    cases["arch.pt"] = r"arch\.pt is not a valid riskmpc model checkpoint: weights do not match the architecture"
    blob = torch.load(path, weights_only=True)
    blob["metadata"]["model"]["arch"] = "transformer"
    torch.save(blob, tmp_path / "unknown.pt")
    cases["unknown.pt"] = r"unknown\.pt is not a valid riskmpc model checkpoint: weights do not match"
    for name, message in cases.items():
        with pytest.raises(ValueError, match=message):
            load_checkpoint(tmp_path / name)
    (tmp_path / "folder.pt").mkdir()
    with pytest.raises(FileNotFoundError, match="folder.pt"):
        load_checkpoint(tmp_path / "folder.pt")


def _weights(tmp_path: Path) -> Path:
    """A copy of the shipped planner weights (no torch needed)."""
    from riskmpc.prediction.neural.predictor import shipped_model_path

    out = tmp_path / "w.npz"
    out.write_bytes(shipped_model_path("planner", "npz").read_bytes())
    return out


def _rewrite(src: Path, dst: Path, header=None, drop: str | None = None, replace: dict | None = None) -> Path:
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    if header is not None:
        arrays["header"] = np.array(json.dumps(header(json.loads(str(arrays["header"])))))
    if drop is not None:
        arrays.pop(drop)
    arrays.update(replace or {})
    np.savez(dst, **arrays)
    return dst


def test_weights_file_faults_name_the_file_and_the_fault(tmp_path):
    from riskmpc.prediction.neural.inference import NumpyEnsemble
    from riskmpc.prediction.neural.predictor import NeuralPredictor

    good = _weights(tmp_path)
    _, meta = NumpyEnsemble.load(good)
    assert meta["dt"] > 0
    raw = good.read_bytes()
    (tmp_path / "truncated.npz").write_bytes(raw[: len(raw) // 2])
    (tmp_path / "foreign.npz").write_bytes(b"GIF89a not weights")
    np.savez(tmp_path / "other.npz", a=np.zeros(2))
    with zipfile.ZipFile(tmp_path / "nojson.npz", "w") as z:
        with z.open("header.npy", "w") as fh:
            np.lib.format.write_array(fh, np.array("{not json"))
    np.savez(tmp_path / "pickled.npz", header=np.array([{"format": 1}], dtype=object))
    _rewrite(good, tmp_path / "noscalar.npz", header=lambda h: {k: v for k, v in h.items() if k != "hidden"})
    _rewrite(good, tmp_path / "missing.npz", drop="head2_w")
    _rewrite(good, tmp_path / "shape.npz", replace={"head2_w": np.zeros((1, 3, 3), dtype=np.float32)})
    _rewrite(good, tmp_path / "dtype.npz", replace={"scale": np.array(["a"])})
    _rewrite(good, tmp_path / "hidden.npz", header=lambda h: {**h, "hidden": 16})
    cases = {
        "truncated.npz": "not a riskmpc weights file",
        "foreign.npz": "not a riskmpc weights file",
        "other.npz": "not a riskmpc weights file",
        "nojson.npz": "not a riskmpc weights file",
        "pickled.npz": "not a riskmpc weights file",
        "noscalar.npz": "header lacks 'hidden'",
        "missing.npz": "lacks the array 'head2_w'",
        "shape.npz": "head2_w has shape",
        "dtype.npz": "scale",
        "hidden.npz": "has shape",
    }
    for name, message in cases.items():
        with pytest.raises(ValueError, match=rf"{name}: .*{message}"):
            NumpyEnsemble.load(tmp_path / name)
        with pytest.raises(ValueError, match=rf"{name}: "):
            NeuralPredictor.from_weights(tmp_path / name)


# --------------------------------------------------------------------------- data files
def test_malformed_ethucy_lines_give_the_path_and_the_line(tmp_path):
    from riskmpc.data.ethucy import load_ethucy

    good = "0 1 1.0 2.0\n10 1 1.1 2.0\n# a comment\n\n20 1 1.2 2.0\n"
    cases = {
        "fields": (good + "30 1 1.3\n", 6, "expected 4 whitespace-separated fields"),
        "number": (good + "30 1 abc 2.0\n", 6, "x must be a number"),
        "nan": (good + "30 1 1.3 nan\n", 6, "y must be finite"),
        "id": ("0 1.5 1.0 2.0\n", 1, "ped_id must be an integer"),
        "duplicate": (good + "20 1 1.3 2.1\n", 6, "pedestrian 1 annotated twice in frame 20 \\(first at line 5\\)"),
    }
    for name, (text, line, message) in cases.items():
        path = tmp_path / f"{name}.txt"
        path.write_text(text)
        with pytest.raises(ValueError, match=rf"{name}\.txt:{line}: {message}"):
            load_ethucy(path)
    binary = tmp_path / "binary.txt"
    binary.write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(ValueError, match=r"binary\.txt: not a text file"):
        load_ethucy(binary)
    empty = tmp_path / "empty.txt"
    empty.write_text("# nothing\n")
    with pytest.raises(ValueError, match=r"empty\.txt: holds no annotations"):
        load_ethucy(empty)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(line=st.integers(0, 4), text=st.text(alphabet="0123456789.- eE+nafix#", max_size=24))
def test_any_corrupted_line_is_read_or_named(tmp_path, line, text):
    """One line of a valid file replaced by arbitrary text: the file is read, or the ValueError names the
    file and that line (or, for a duplicate annotation, the line it duplicates)."""
    from riskmpc.data.ethucy import load_ethucy

    lines = ["0 1 1.0 2.0", "10 1 1.1 2.0", "20 1 1.2 2.0", "0 2 3.0 1.0", "10 2 3.1 1.0"]
    lines[line] = text.replace("\n", " ")
    path = tmp_path / "recording.txt"
    path.write_text("\n".join(lines) + "\n")
    try:
        rec = load_ethucy(path)
    except ValueError as exc:
        assert str(exc).startswith(f"{path}:{line + 1}: ") or (
            str(exc).startswith(f"{path}:") and "annotated twice" in str(exc) and f"line {line + 1}" in str(exc)
        ), str(exc)
    else:
        assert rec.num_samples in (4, 5)


@pytest.mark.slow
def test_a_damaged_acados_solver_is_rebuilt_with_a_warning(tmp_path, caplog):
    from riskmpc.install.acados import AcadosUnavailable, load_template

    try:
        load_template()
    except AcadosUnavailable:
        pytest.skip("acados not installed")
    from riskmpc.planning.solvers.acados.solver import AcadosSolver

    cfg = paper_planner_config({"solver": {"type": "acados", "codegen_dir": str(tmp_path), "max_solve_ms": 1e5}})
    cfg, data = problem(cfg, obstacles=1, static=1, seed=1)
    first = AcadosSolver(cfg)
    assert first.wait_until_compiled()  # before any solve: the OCP of the capacities, built now
    ref = first.solve(data, cold_guess(data, cfg))
    (lib,) = tmp_path.rglob("libacados_ocp_solver_*.so")
    assert check_library(lib) is None
    damaged = lib.with_name("damaged.tmp")
    damaged.write_bytes(lib.read_bytes()[:1000])
    os.replace(damaged, lib)
    with caplog.at_level(logging.WARNING, logger="riskmpc"):
        again = AcadosSolver(cfg)
        out = again.solve(data, cold_guess(data, cfg))
    assert check_library(lib) is None and out.extra["build_ms"] > 0  # rebuilt by this solve
    np.testing.assert_array_equal(out.controls, ref.controls)
    (warning,) = _warnings(caplog)
    assert warning.startswith(f"compiled library {lib} deleted, it will be rebuilt") and "truncated" in warning


@pytest.mark.parametrize("arch", ["gru", "lstm", "mlp"])
def test_every_architecture_passes_the_weights_check(tmp_path, arch):
    """The shapes the check requires are those ``save`` writes, for every architecture, depth, neighbour
    pooling and ensemble size; the loaded weights predict as the model."""
    torch = pytest.importorskip("torch")
    from riskmpc.prediction.neural.inference import NumpyEnsemble
    from riskmpc.prediction.neural.models import EnsembleModel, TrajectoryModel

    torch.manual_seed(2)
    for layers, neighbours, members in ((1, 0, 1), (2, 3, 2)):
        nets = [TrajectoryModel(arch, 5, 4, hidden=6, layers=layers, neighbours=neighbours) for _ in range(members)]
        model = nets[0] if members == 1 else EnsembleModel(nets)
        fast = NumpyEnsemble(model.eval())
        loaded, _ = NumpyEnsemble.load(fast.save(tmp_path / f"{layers}.npz", {"dt": 0.4}))
        k = neighbours
        args = (np.random.default_rng(0).normal(size=(2, 5, 2)), np.zeros((2, k, 2, 2)) if k else None,
                np.ones((2, k), dtype=bool) if k else None)
        for a, b in zip(fast.predict(*args), loaded.predict(*args), strict=True):
            np.testing.assert_array_equal(a, b)
