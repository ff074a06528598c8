"""The compiled forward pass of a GRU ensemble (``NumpyEnsemble.fused``) against the NumPy pass and torch, its
building blocks (products, tanh, softplus), the compiled time mapping of ``NeuralPredictor`` against the NumPy
formulas it replaces, the neighbour search against a stable sort, and no compilation after construction."""

from __future__ import annotations

import math
import subprocess
import sys

import numba
import numpy as np
import pytest
import torch

from riskmpc.prediction.neighbours import nearest_among_histories, nearest_neighbours
from riskmpc.prediction.neural import fused as fused_kernels
from riskmpc.prediction.neural.inference import NumpyEnsemble
from riskmpc.prediction.neural.models import EnsembleModel, TrajectoryModel
from riskmpc.prediction.neural.predictor import NeuralPredictor, _finish, shipped_model_path

F32 = np.float32


def _gru(members: int, layers: int, neighbours: int, cv_residual: bool = True, hidden: int = 12, obs: int = 6,
         pred: int = 4, spread: float = 0.3, seed: int = 5) -> EnsembleModel | TrajectoryModel:
    torch.manual_seed(seed)
    models = [TrajectoryModel("gru", obs, pred, hidden=hidden, layers=layers, displacement_scale=0.2 + 0.3 * k,
                              cv_residual=cv_residual, neighbours=neighbours, neighbour_scale=1.0 + k).eval()
              for k in range(members)]
    for m in models:  # trained-looking weights (the heads start near zero), large enough to saturate gates
        with torch.no_grad():
            for p in m.parameters():
                p.add_(spread * torch.randn_like(p))
    return models[0] if members == 1 else EnsembleModel(models)


def _inputs(batch: int, obs: int, k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    gen = np.random.default_rng(seed)
    x = (np.cumsum(gen.normal(0.0, 0.4, (batch, obs, 2)), axis=1) + 3.0).astype(F32)
    nb = (x[:, -1][:, None, None, :] + gen.normal(0.0, 1.5, (batch, k, 2, 2))).astype(F32)
    mask = gen.random((batch, k)) > 0.3
    return x, nb, mask


def _both(fast: NumpyEnsemble, *args: np.ndarray | None) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """The compiled pass's and the NumPy pass's predictions."""
    assert fast.fused
    got = fast.predict(*args)
    fast.fused = False
    try:
        ref = fast.predict(*args)
    finally:
        fast.fused = True
    return got, ref


# ----------------------------------------------------------------------------- the compiled pass
@pytest.mark.parametrize(("members", "layers", "neighbours", "cv_residual", "hidden", "batch"),
                         [(1, 1, 0, True, 12, 1), (2, 1, 6, True, 16, 10), (3, 2, 3, False, 13, 7),
                          (2, 3, 1, True, 6, 1), (2, 1, 4, True, 9, 70), (1, 2, 2, False, 5, 3)])
def test_fused_pass_predicts_like_numpy_and_torch(members: int, layers: int, neighbours: int, cv_residual: bool,
                                                 hidden: int, batch: int) -> None:
    """Any depth, width (odd ones included: the products' remainders), ensemble size and batch (one obstacle,
    an odd count, many), with or without social pooling, masked neighbours, none at all or all masked out."""
    model = _gru(members, layers, neighbours, cv_residual, hidden)
    fast = NumpyEnsemble(model)
    assert fast.fused and fast._kernel is not None
    x, nb, mask = _inputs(batch, 6, neighbours)
    cases: list[tuple[np.ndarray | None, np.ndarray | None]] = [(None, None)]
    if neighbours:
        cases += [(nb, mask), (nb, None), (nb[:, :0], mask[:, :0]), (nb, np.zeros_like(mask))]
    for n_in, m_in in cases:
        got, ref = _both(fast, x, n_in, m_in)
        want = model.predict(torch.as_tensor(x), None if n_in is None else torch.as_tensor(n_in),
                             None if m_in is None else torch.as_tensor(m_in))
        for g, r, w in zip(got, ref, want, strict=True):
            assert g.dtype == np.float32 and g.shape == tuple(w.shape) and g.flags.c_contiguous
            np.testing.assert_allclose(g, w.numpy(), rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(g, r, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(got[1], np.swapaxes(got[1], -1, -2))
        # the rows do not depend on each other: one obstacle alone gets its own numbers
        alone = fast.predict(x[-1:], None if n_in is None else n_in[-1:], None if m_in is None else m_in[-1:])
        np.testing.assert_allclose(alone[0][0], got[0][-1], rtol=1e-6, atol=1e-6)
    empty = fast.predict(x[:0], nb[:0] if neighbours else None, mask[:0] if neighbours else None)
    assert empty[0].shape == (0, 4, 2) and empty[1].shape == (0, 4, 2, 2)


def test_fused_pass_of_the_shipped_model_and_its_weights_file(tmp_path) -> None:
    """The planner's model at 10 obstacles (the benchmark's case): the compiled pass, the NumPy pass and the
    torch checkpoint agree, and the weights file read back without torch gives the same numbers bit for bit."""
    torch_pred = NeuralPredictor.from_checkpoint(shipped_model_path("planner"))
    shipped = NeuralPredictor.shipped("planner")._inference_model()
    assert isinstance(shipped, NumpyEnsemble) and shipped.fused
    x, nb, mask = _inputs(10, shipped.obs_length, shipped.neighbours, seed=3)
    got, ref = _both(shipped, x, nb, mask)
    assert torch_pred.model is not None
    want = torch_pred.model.predict(torch.as_tensor(x), torch.as_tensor(nb), torch.as_tensor(mask))
    np.testing.assert_allclose(got[0], want[0].numpy(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(got[1], want[1].numpy(), rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(got[0], ref[0], rtol=0, atol=1e-5)
    loaded, _ = NumpyEnsemble.load(shipped.save(tmp_path / "w.npz"))
    for a, b in zip(loaded.predict(x, nb, mask), got, strict=True):
        np.testing.assert_array_equal(a, b)


def test_predict_centred_is_predict_of_the_centred_inputs() -> None:
    """``predict_centred`` (what NeuralPredictor calls) rounds the same float64 differences to float32 as
    centring in NumPy first would: the same numbers, in the compiled pass and in NumPy."""
    gen = np.random.default_rng(4)
    hist = np.cumsum(gen.normal(0.0, 0.3, (9, 6, 2)), axis=1) + gen.uniform(-1e4, 1e4, (9, 1, 2))
    nb = hist[:, -1][:, None, None, :] + gen.normal(0.0, 2.0, (9, 3, 2, 2))
    mask = gen.random((9, 3)) > 0.2
    origin = hist[:, -1:, :]
    for model in (_gru(2, 1, 3), TrajectoryModel("lstm", 6, 4, hidden=8, neighbours=3).eval()):
        fast = NumpyEnsemble(model)
        for fused in ([True, False] if fast.fused else [False]):
            fast.fused = fused
            a = fast.predict_centred(hist, nb, mask)
            b = fast.predict(hist - origin, nb - origin[:, :, None, :], mask)
            for u, v in zip(a, b, strict=True):
                np.testing.assert_array_equal(u, v)


def test_fused_pass_non_finite_weights_and_inputs() -> None:
    """A non-finite recurrent weight makes every row non-finite (0 * inf = NaN at the first step, as in
    torch; a NaN weight too); a NaN in one obstacle's history only that row; a NaN in a masked-out neighbour
    nothing."""
    x, nb, mask = _inputs(5, 6, 3)
    for value in (math.inf, math.nan):
        model = _gru(2, 1, 3)
        assert isinstance(model, EnsembleModel)
        with torch.no_grad():
            model.members[1].encoder.weight_hh_l0[4, 2] = value
        fast = NumpyEnsemble(model)
        assert not fast._rnn[0].hh_finite
        got, ref = _both(fast, x, nb, mask)
        want = model.predict(torch.as_tensor(x), torch.as_tensor(nb), torch.as_tensor(mask))
        for g, r, w in zip(got, ref, want, strict=True):
            assert not np.isfinite(g.reshape(5, -1)).all(axis=1).any()
            np.testing.assert_array_equal(np.isfinite(g), np.isfinite(w.numpy()))
            np.testing.assert_array_equal(np.isfinite(g), np.isfinite(r))
    fast = NumpyEnsemble(_gru(2, 1, 3))
    bad = x.copy()
    bad[2, 1, 0] = np.nan
    padded = nb.copy()
    padded[~mask] = np.nan
    out = fast.predict(bad, padded, mask)
    rows = np.isfinite(out[1].reshape(5, -1)).all(axis=1) & np.isfinite(out[0].reshape(5, -1)).all(axis=1)
    np.testing.assert_array_equal(rows, [True, True, False, True, True])
    np.testing.assert_array_equal(out[0][rows], fast.predict(x, nb, mask)[0][rows])


# ----------------------------------------------------------------------------- building blocks
@numba.njit(error_model="numpy")
def _apply_tanh(a: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    for i in range(a.size):
        out[i] = fused_kernels._tanh(a[i])


@numba.njit(error_model="numpy")
def _apply_softplus(a: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    for i in range(a.size):
        out[i] = fused_kernels._softplus(a[i])


def _ulps(got: np.ndarray, exact: np.ndarray) -> np.ndarray:
    return np.abs(got.astype(np.float64) - exact) / np.spacing(np.abs(exact).astype(F32)).astype(np.float64)


def test_tanh_and_softplus_without_libm() -> None:
    """The compiled pass's tanh is within 1.5 ulp of the exact one (NumPy's float32 tanh: 1.4), its softplus
    correctly rounded (0.5 ulp, where it matters: above -60, below which eps = 1e-3 swamps it); both keep
    NaN, infinities and tiny values."""
    x = np.concatenate([np.linspace(-12.0, 12.0, 2_000_001, dtype=F32), np.geomspace(1e-30, 2.0, 200_001).astype(F32),
                        -np.geomspace(1e-30, 2.0, 200_001).astype(F32)])
    out = np.empty_like(x)
    _apply_tanh(x, out)
    assert _ulps(out, np.tanh(x.astype(np.float64))).max() <= 1.5
    assert _ulps(np.tanh(x), np.tanh(x.astype(np.float64))).max() <= 1.5  # NumPy's own, for comparison
    special = np.array([np.nan, np.inf, -np.inf, 0.0, 1e30, -1e-40, 9.0], dtype=F32)
    got = np.empty_like(special)
    _apply_tanh(special, got)
    np.testing.assert_array_equal(got, [np.nan, 1.0, -1.0, 0.0, 1.0, F32(-1e-40), np.tanh(F32(9.0))])
    y = np.linspace(-60.0, 60.0, 2_000_001, dtype=F32)
    _apply_softplus(y, soft := np.empty_like(y))
    assert _ulps(soft, np.logaddexp(0.0, y.astype(np.float64))).max() <= 0.5 + 1e-4
    with np.errstate(invalid="ignore"):
        special = np.array([np.nan, np.inf, -np.inf, 0.0, 1e30, -100.0], dtype=F32)
        _apply_softplus(special, got := np.empty_like(special))
    assert np.isnan(got[0]) and got[1] == np.inf and 0.0 <= got[2] < 1e-37 and got[3] == F32(math.log(2.0))
    assert got[4] == F32(1e30) and 0.0 <= got[5] < 1e-37


@pytest.mark.parametrize(("rows", "k", "n"), [(1, 1, 1), (2, 4, 16), (3, 5, 7), (10, 64, 192), (7, 13, 60)])
def test_gemm_sums_in_input_order(rows: int, k: int, n: int) -> None:
    """``_gemm`` is the plain loop's float32 arithmetic (sums in input order), whatever the blocking."""
    gen = np.random.default_rng(rows * 100 + k)
    x = gen.normal(0.0, 1.0, (rows, k)).astype(F32)
    w = gen.normal(0.0, 1.0, (k, n)).astype(F32)
    w.setflags(write=False)
    out = np.empty((rows, n), dtype=F32)
    fused_kernels._gemm(x, w, out)
    want = np.zeros((rows, n), dtype=F32)
    for i in range(k):
        want += x[:, i : i + 1] * w[i]
    np.testing.assert_array_equal(out, want)


# ----------------------------------------------------------------------------- time mapping and checks
def _reference_rows(offsets: np.ndarray, cov: np.ndarray, tau: np.ndarray, dtm: float, min_std: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The NumPy formulas ``_finish`` replaces: which rows are usable, and their mapping to the times tau."""
    b, n = offsets.shape[:2]
    with np.errstate(over="ignore", invalid="ignore"):
        finite = np.isfinite(np.add.reduce(offsets.reshape(b, -1), axis=1) + np.add.reduce(cov.reshape(b, -1), axis=1))
        det = cov[..., 0, 0] * cov[..., 1, 1] - cov[..., 0, 1] * cov[..., 1, 0]
        finite &= np.logical_and.reduce((cov[..., 0, 0] > 0) & (det > 0), axis=1)
    offsets, cov, tau = offsets[finite], cov[finite], tau[finite]
    b, h = offsets.shape[0], tau.shape[1]
    if b and h <= n and np.all(tau == tau[:1]) and np.all(np.abs(tau[0] - dtm * np.arange(1, h + 1)) <= 1e-9 * dtm):
        return finite, offsets[:, :h], cov[:, :h]
    mean_ext = np.concatenate([np.zeros((b, 1, 2)), offsets], axis=1)
    cov_ext = np.concatenate([np.broadcast_to(np.eye(2) * min_std**2, (b, 1, 2, 2)), cov], axis=1)
    tau = np.maximum(tau, 0.0)
    t_end = n * dtm
    inside = tau <= t_end + 1e-12
    x = np.clip(tau / dtm, 0.0, float(n))
    k = np.minimum(np.floor(x).astype(int), n - 1)
    w = (x - k)[..., None]
    r = np.arange(b)[:, None]
    m_in = (1.0 - w) * mean_ext[r, k] + w * mean_ext[r, k + 1]
    c_in = (1.0 - w[..., None]) * cov_ext[r, k] + w[..., None] * cov_ext[r, k + 1]
    vel = (mean_ext[:, n] - mean_ext[:, n - 1]) / dtm
    m_out = mean_ext[:, n][:, None, :] + np.maximum(tau - t_end, 0.0)[..., None] * vel[:, None, :]
    c_out = cov_ext[:, n][:, None] * ((np.maximum(tau, t_end) / t_end) ** 2)[..., None, None]
    return (finite, np.where(inside[..., None], m_in, m_out), np.where(inside[..., None, None], c_in, c_out))


def test_finish_is_the_numpy_time_mapping_and_checks() -> None:
    """Bit for bit the NumPy formulas: on the model's own grid, between grid points, before the first and
    beyond the last, rows asking for different times, and rows that are not finite or not positive
    definite (left to the fallback)."""
    gen = np.random.default_rng(7)
    dtm, n, min_std = 0.15, 12, 0.05
    for trial in range(300):
        b, h = int(gen.integers(1, 8)), int(gen.integers(1, 30))
        offsets = gen.normal(0.0, 1.0, (b, n, 2))
        a = gen.normal(0.0, 1.0, (b, n, 2, 2))
        cov = a @ np.swapaxes(a, -1, -2) + 1e-3 * np.eye(2)
        if trial % 3 == 0:
            offsets[0, int(gen.integers(n)), 1] = np.nan
        if trial % 5 == 0:
            cov[-1, int(gen.integers(n))] = [[1.0, 2.0], [2.0, 1.0]]
        if trial % 7 == 0:
            offsets[0, 0, 0] = 1e308  # its sum overflows
            offsets[0, 1, 0] = 1e308
        kind = trial % 4
        if kind == 0:
            tau = np.broadcast_to(dtm * np.arange(1, h + 1), (b, h)).copy()
        elif kind == 1:
            tau = np.broadcast_to(gen.uniform(-0.3, 0.5) + 0.1 * np.arange(1, h + 1), (b, h)).copy()
        else:
            tau = gen.uniform(-0.5, 4.0, (b, h))
        origin = gen.uniform(-50.0, 50.0, (b, 2))
        mean_out, cov_out, good = np.empty((b, h, 2)), np.empty((b, h, 2, 2)), np.empty(b, dtype=np.bool_)
        _finish(offsets, cov, origin, tau, dtm, min_std**2, True, mean_out, cov_out, good)
        finite, m, c = _reference_rows(offsets, cov, tau, dtm, min_std)
        np.testing.assert_array_equal(good, finite)
        np.testing.assert_array_equal(mean_out[good], origin[good][:, None, :] + m)
        np.testing.assert_array_equal(cov_out[good], c)
        if kind == 1:  # one row of tau serves all rows
            _finish(offsets, cov, origin, tau[:1].copy(), dtm, min_std**2, True, mean_out, cov_out, good)
            np.testing.assert_array_equal(mean_out[good], origin[good][:, None, :] + m)


# ----------------------------------------------------------------------------- neighbours
def _reference_nearest(centre: np.ndarray, cur: np.ndarray, prev: np.ndarray, k: int, exclude: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    out = np.zeros((centre.shape[0], k, 2, 2))
    mask = np.zeros((centre.shape[0], k), dtype=bool)
    for b in range(centre.shape[0]):
        with np.errstate(over="ignore", invalid="ignore"):
            d = np.sqrt((cur[:, 0] - centre[b, 0]) ** 2 + (cur[:, 1] - centre[b, 1]) ** 2)
        d = np.where(d < np.inf, d, np.inf)
        if exclude[b] >= 0:
            d[exclude[b]] = np.inf
        for s, i in enumerate(np.argsort(d, kind="stable")[:k]):
            if d[i] < np.inf:
                out[b, s] = prev[i], cur[i]
                mask[b, s] = True
    return out, mask


def test_nearest_neighbours_are_a_stable_sorts_first_k() -> None:
    """The insertion search keeps a stable sort's order (ties: the earlier candidate), leaves out the
    excluded and non-finite candidates; ``nearest_among_histories`` is the search among histories."""
    gen = np.random.default_rng(11)
    for trial in range(2000):
        n, b, k = int(gen.integers(1, 15)), int(gen.integers(1, 6)), int(gen.integers(1, 8))
        cur = gen.integers(-3, 3, (n, 2)).astype(float) if trial % 2 else gen.normal(size=(n, 2))  # ties
        if trial % 5 == 0:
            cur[gen.random(n) < 0.2] = np.nan
        if trial % 7 == 0:
            cur[gen.random(n) < 0.2] = 1e308  # its distance overflows
        prev = cur + gen.normal(size=(n, 2))
        centre = gen.integers(-3, 3, (b, 2)).astype(float)
        exclude = gen.integers(-1, n, b)
        got = nearest_neighbours(centre, cur, prev, k, exclude)
        want = _reference_nearest(centre, cur, prev, k, exclude)
        np.testing.assert_array_equal(got[1], want[1])
        np.testing.assert_array_equal(got[0], want[0])
        hist = gen.normal(size=(n, 3, 2))
        got = nearest_among_histories(hist, k)
        want = _reference_nearest(hist[:, -1], hist[:, -1], hist[:, -2], k, np.arange(n))
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])


# ----------------------------------------------------------------------------- compilation
_NO_COMPILE = r"""
from numba.core.registry import CPUDispatcher
import numpy as np
from riskmpc.prediction import cv, neighbours, online
from riskmpc.prediction.neural import fused, inference, predictor
from riskmpc.prediction.neural.predictor import NeuralPredictor
from riskmpc.prediction.online import OnlineCalibratedPredictor
from riskmpc.planning.perceive import compile_kernels
from riskmpc.types import Track

kernels = {f"{m.__name__}.{a}": v for m in (cv, neighbours, online, inference, fused, predictor)
           for a, v in vars(m).items() if isinstance(v, CPUDispatcher)}
import sys
if sys.argv[1] == "planner":
    compile_kernels()  # what the planner compiles before its predictor
pred = OnlineCalibratedPredictor(NeuralPredictor.shipped("planner"))
before = {k: len(d.signatures) for k, d in kernels.items()}
rng = np.random.default_rng(0)
for step in range(40):
    t = 0.15 * (step + 20)
    count = [1, 3, 10, 25][step % 4]
    jitter = 0.0 if step % 3 else 0.01  # off the model's grid: interpolated histories
    tracks = [Track(id=i, times=t - 0.15 * np.arange(12 if i % 5 else 3)[::-1] + jitter * i,
                    positions=rng.normal(0, 3, 2) + np.cumsum(rng.normal(0, 0.1, (12 if i % 5 else 3, 2)), 0))
              for i in range(count)]
    pred.predict(tracks, 25, 0.15, now=t + 0.05)
    pred.predict(tracks, 12, 0.15)
grew = [k for k, d in kernels.items() if len(d.signatures) != before[k]]
print(f"compiled in the loop: {grew}" if grew else "ok")
"""


@pytest.mark.slow
@pytest.mark.parametrize("context", ["planner", "standalone"])
def test_no_prediction_kernel_compiles_after_construction(context: str) -> None:
    """In a fresh process, the neural predictor calibrated online compiles (or loads) all its kernels when it
    is built, its fallback's CV filter among them, inside a planner (after the planner's own kernels) or alone:
    predictions of any layout (one obstacle or many, on the model's grid or off it, short tracks for the
    fallback, another horizon) compile nothing more."""
    out = subprocess.run([sys.executable, "-c", _NO_COMPILE, context], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stdout + out.stderr[-2000:]
