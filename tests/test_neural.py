"""Neural predictor: models, losses, calibration, training, checkpoints and the NeuralPredictor."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2, multivariate_normal

from riskmpc.data.ethucy import Recording, Segment
from riskmpc.prediction.base import Predictor
from riskmpc.prediction.neural.calibration import (
    apply_scales,
    chi2_2dof_quantile,
    coverage,
    fit_covariance_scales,
    gaussian_nll_np,
    mahalanobis_sq,
)
from riskmpc.prediction.neural.checkpoint import load_checkpoint, save_checkpoint
from riskmpc.prediction.neural.inference import NumpyEnsemble
from riskmpc.prediction.neural.losses import displacement_nll, gaussian_nll, get_loss, mse_loss
from riskmpc.prediction.neural.models import (
    ARCHITECTURES,
    EnsembleModel,
    ModelFingerprint,
    TrajectoryModel,
    build_model,
    covariance_from_cholesky,
    history_features,
)
from riskmpc.prediction.neural.predictor import FALLBACK_SOURCE, PROTOCOLS, NeuralPredictor, shipped_model_path
from riskmpc.prediction.neural.samples import make_samples
from riskmpc.prediction.neural.train import TrainConfig, predict_windows, split_by_recording, train_model
from riskmpc.types import Track


# ----------------------------------------------------------------------------- models
@pytest.mark.parametrize("arch", ARCHITECTURES)
@pytest.mark.parametrize("neighbours", [0, 4])
def test_shapes_and_positive_definite(arch: str, neighbours: int) -> None:
    torch.manual_seed(0)
    model = TrajectoryModel(arch, 6, 5, hidden=16, displacement_scale=0.3, neighbours=neighbours)
    x = torch.cumsum(torch.randn(7, 6, 2) * 3.0, dim=1)
    nb = torch.randn(7, 4, 2, 2) * 5
    mask = torch.rand(7, 4) > 0.3
    mean, chol = model(x, nb, mask)
    assert mean.shape == (7, 5, 2) and chol.shape == (7, 5, 2, 2)
    assert torch.all(chol[..., 0, 1] == 0) and torch.all(chol[..., 0, 0] > 0) and torch.all(chol[..., 1, 1] > 0)
    m, cov = model.predict(x, nb, mask)
    assert m.shape == (7, 5, 2)
    # predict writes Sigma = L L^T out; it equals the factor of forward, scaled to m^2
    scale = float(model.displacement_scale)
    torch.testing.assert_close(cov, covariance_from_cholesky(chol) * scale**2, rtol=1e-6, atol=1e-9)
    torch.testing.assert_close(m, x[:, -1:, :] + mean * scale)
    assert torch.all(torch.linalg.eigvalsh(cov.double()) > 0)
    assert torch.allclose(cov, cov.transpose(-1, -2))
    # translation invariance: offsets do not depend on where the track is
    mean2, _ = model(x + 100.0, nb + 100.0, mask)
    assert torch.allclose(mean, mean2, atol=1e-3)
    rebuilt = build_model(model.config())
    rebuilt.load_state_dict(model.state_dict())
    assert torch.equal(rebuilt(x, nb, mask)[0], mean)


def test_ensemble_is_the_mixture_of_its_members(tmp_path: Path) -> None:
    torch.manual_seed(2)
    members = [TrajectoryModel("mlp", 5, 3, hidden=8, neighbours=2).eval() for _ in range(3)]
    ens = EnsembleModel(members)
    x = torch.cumsum(torch.randn(4, 5, 2), dim=1)
    mean, cov = ens.predict(x)
    outs = [m.predict(x) for m in members]
    mus = torch.stack([o[0] for o in outs])
    torch.testing.assert_close(mean, mus.mean(0))
    spread = ((mus - mean)[..., :, None] * (mus - mean)[..., None, :]).mean(0)
    torch.testing.assert_close(cov, torch.stack([o[1] for o in outs]).mean(0) + spread)
    assert torch.all(torch.linalg.eigvalsh(cov.double()) > 0)
    path = save_checkpoint(tmp_path / "ens.pt", ens, {"dt": 0.4})
    loaded, meta = load_checkpoint(path)
    assert isinstance(loaded, EnsembleModel) and len(meta["model"]["members"]) == 3
    torch.testing.assert_close(loaded.predict(x)[0], mean)
    with pytest.raises(ValueError, match="must share"):
        EnsembleModel([members[0], TrajectoryModel("gru", 5, 3, hidden=8, neighbours=2)])


@pytest.mark.parametrize("arch", ARCHITECTURES)
@pytest.mark.parametrize(("members", "layers", "neighbours", "cv_residual", "batch"),
                         [(1, 1, 0, True, 5), (3, 1, 3, True, 5), (2, 2, 3, False, 5), (3, 3, 0, True, 5),
                          (2, 3, 1, True, 1)])
def test_numpy_ensemble_predicts_like_its_members(arch: str, members: int, layers: int, neighbours: int,
                                                  cv_residual: bool, batch: int, tmp_path) -> None:
    torch.manual_seed(5)
    models = [
        TrajectoryModel(arch, 6, 4, hidden=12, layers=layers, displacement_scale=0.2 + 0.3 * k,
                        cv_residual=cv_residual, neighbours=neighbours, neighbour_scale=1.0 + k).eval()
        for k in range(members)
    ]
    for m in models:  # trained-looking weights: the heads start near zero
        with torch.no_grad():
            for p in m.parameters():
                p.add_(0.3 * torch.randn_like(p))
    model = models[0] if members == 1 else EnsembleModel(models)
    fast = NumpyEnsemble(model)
    # its weights file: read back without torch, the same numbers bit for bit
    loaded, meta = NumpyEnsemble.load(fast.save(tmp_path / "weights.npz", {"dt": 0.4, "note": "x"}))
    assert meta == {"dt": 0.4, "note": "x"} and loaded.members == members and loaded.arch == arch
    x = torch.cumsum(torch.randn(batch, 6, 2) * 0.4, dim=1) + 3.0
    nb = x[:, -1][:, None, None, :] + torch.randn(batch, neighbours, 2, 2)
    mask = torch.rand(batch, neighbours) > 0.4
    cases = [(None, None), (nb, mask), (nb, None), (nb[:, :0], mask[:, :0]), (nb, torch.zeros_like(mask))]
    cases = cases if neighbours else [(None, None)]
    for n_in, m_in in cases:
        want = model.predict(x, n_in, m_in)
        args = (x.numpy(), None if n_in is None else n_in.numpy(), None if m_in is None else m_in.numpy())
        got = fast.predict(*args)
        for w, g, r in zip(want, got, loaded.predict(*args), strict=True):
            assert g.dtype == np.float32 and g.shape == tuple(w.shape)
            np.testing.assert_allclose(g, w.numpy(), rtol=1e-5, atol=1e-5)
            np.testing.assert_array_equal(r, g)
    assert NumpyEnsemble.supports(model)
    empty = fast.predict(x[:0].numpy(), nb[:0].numpy(), mask[:0].numpy())  # no obstacle: empty arrays
    assert empty[0].shape == (0, 4, 2) and empty[1].shape == (0, 4, 2, 2)
    with pytest.raises(ValueError, match="positions must have shape"):
        fast.predict(x[:, 1:].numpy())
    if neighbours:
        with pytest.raises(ValueError, match="neighbours must have shape"):
            fast.predict(x.numpy(), nb[:, :, :1].numpy(), mask.numpy())
        with pytest.raises(ValueError, match="mask must have shape"):
            fast.predict(x.numpy(), nb.numpy(), mask[:, :, None].numpy())


def test_numpy_ensemble_masked_neighbours_and_large_batches() -> None:
    """A masked-out neighbour never reaches the output (NaN padding included, as torch's masked_fill), in the
    compiled forward pass and in NumPy; and in NumPy a batch above ``rows_single_thread`` runs under a
    one-thread BLAS limit with the same numbers."""
    import threadpoolctl

    from riskmpc.prediction.neural import inference

    torch.manual_seed(8)
    model = EnsembleModel([TrajectoryModel("gru", 5, 3, hidden=16, neighbours=4).eval() for _ in range(2)])
    fast = NumpyEnsemble(model)
    gen = np.random.default_rng(8)
    x = np.cumsum(gen.normal(0.0, 0.3, (40, 5, 2)), axis=1).astype(np.float32)
    nb = (x[:, -1][:, None, None, :] + gen.normal(0.0, 2.0, (40, 4, 2, 2))).astype(np.float32)
    mask = gen.random((40, 4)) > 0.5
    padded = nb.copy()
    padded[~mask] = np.nan
    ref = fast.predict(x, nb, mask)
    got = fast.predict(x, padded, mask)
    assert np.all(np.isfinite(got[0])) and np.all(np.isfinite(got[1]))
    np.testing.assert_array_equal(got[0], ref[0])
    want = model.predict(torch.as_tensor(x), torch.as_tensor(padded), torch.as_tensor(mask))
    np.testing.assert_allclose(got[0], want[0].numpy(), rtol=1e-5, atol=1e-5)
    assert fast.fused  # a GRU: the compiled forward pass; the rest of this test is about the NumPy one
    fast.fused = False
    in_numpy = fast.predict(x, padded, mask)
    assert np.all(np.isfinite(in_numpy[0])) and np.all(np.isfinite(in_numpy[1]))
    np.testing.assert_allclose(in_numpy[0], got[0], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(in_numpy[1], got[1], rtol=1e-5, atol=1e-8)
    # 16 units, 4 neighbours: the social layer (4 rows x 16 x 16 per obstacle) limits a call to 255 obstacles
    assert fast.rows_single_thread == (2**18 - 1) // (4 * 16 * 16)
    fast.rows_single_thread = 10
    seen: list[list[int]] = []
    inner = fast._predict

    def spy(*args: object) -> tuple[np.ndarray, np.ndarray]:
        seen.append([lib["num_threads"] for lib in threadpoolctl.threadpool_info() if lib["user_api"] == "blas"])
        return inner(*args)  # type: ignore[arg-type]

    fast._predict = spy  # type: ignore[method-assign]
    # two BLAS threads to begin with (whatever the machine or an earlier test set), so that the limit shows
    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
        before = [lib["num_threads"] for lib in threadpoolctl.threadpool_info() if lib["user_api"] == "blas"]
        assert before and all(n == 2 for n in before)
        big = fast.predict(x, nb, mask)
        small = fast.predict(x[:10], nb[:10], mask[:10])
        after = [lib["num_threads"] for lib in threadpoolctl.threadpool_info() if lib["user_api"] == "blas"]
        assert seen[0] == [1] * len(before) and seen[1] == before and after == before  # limited, then restored
        np.testing.assert_allclose(big[0][:10], small[0], rtol=1e-6, atol=1e-6)
        assert inference._BLAS is not None

        def threads() -> list[int]:
            return [lib["num_threads"] for lib in threadpoolctl.threadpool_info() if lib["user_api"] == "blas"]

        # overlapping limits (two threads predicting): the last one out restores the thread counts
        first, second = inference._blas_one_thread(), inference._blas_one_thread()
        first.__enter__()
        second.__enter__()
        first.__exit__(None, None, None)
        assert threads() == [1] * len(before)
        second.__exit__(None, None, None)
        assert threads() == before and inference._limit_depth == 0
        import threading

        fast._predict = inner  # type: ignore[method-assign]
        outs: list[np.ndarray] = []

        def work() -> None:
            for _ in range(20):
                outs.append(fast.predict(x, nb, mask)[0])

        def two_threads() -> list[np.ndarray]:
            outs.clear()
            workers = [threading.Thread(target=work) for _ in range(2)]
            for w in workers:
                w.start()
            for w in workers:
                w.join()
            return outs

        outs_numpy = two_threads()
        assert len(outs_numpy) == 40 and all(np.array_equal(o, big[0]) for o in outs_numpy)
        assert threads() == before and inference._limit_depth == 0
        # the compiled pass (no BLAS, no limit) from two threads at once: the same numbers every time
        fast.fused = True
        outs_fused = two_threads()
        assert len(outs_fused) == 40 and all(np.array_equal(o, got[0]) for o in outs_fused)
        assert threads() == before and inference._limit_depth == 0


def test_members_of_other_widths_are_not_stacked_and_the_predictor_still_works() -> None:
    torch.manual_seed(6)
    ens = EnsembleModel([TrajectoryModel("gru", 4, 3, hidden=8), TrajectoryModel("gru", 4, 3, hidden=6)])
    assert not NumpyEnsemble.supports(ens)
    with pytest.raises(ValueError, match="same arch"):
        NumpyEnsemble(ens)
    nested = EnsembleModel([TrajectoryModel("gru", 4, 3, hidden=8), ens])  # type: ignore[list-item]
    assert not NumpyEnsemble.supports(nested)
    pred = NeuralPredictor(ens, {"dt": 0.4})
    out = pred.predict([_track(0, 30), _track(1, 25)], 3, 0.4)
    assert out.sources == ("gru", "gru")
    hist = torch.as_tensor(pred.histories([_track(0, 30)])[0], dtype=torch.float32)
    mean, _ = ens.predict(hist - hist[:, -1:], torch.zeros(1, 0, 2, 2), torch.zeros(1, 0, dtype=torch.bool))
    np.testing.assert_allclose(out.mean[0, 2], _track(0, 30).positions[-1] + mean[0, 2].numpy(), rtol=1e-5)


def test_predictor_follows_weights_changed_after_construction() -> None:
    """The NumPy copy follows every way of changing the model: in place, new objects, members, scales."""
    torch.manual_seed(9)
    members = [TrajectoryModel("gru", 5, 4, hidden=8, neighbours=2).eval() for _ in range(2)]
    pred = NeuralPredictor(EnsembleModel(members), {"dt": 0.4})
    tr = [_track(0, 30), _track(1, 25), _track(2, 28, v=(0.3, 0.8))]

    def reference() -> np.ndarray:  # what the torch model predicts now
        fresh = NeuralPredictor(pred.model, pred.metadata)
        fresh._fast_of = ModelFingerprint(pred.model)  # no NumPy copy: the torch model's own predict
        fresh._fast = None
        return fresh.predict(tr, 4, 0.4).mean

    def check(label: str) -> None:
        np.testing.assert_allclose(pred.predict(tr, 4, 0.4).mean, reference(), rtol=1e-5, atol=1e-6, err_msg=label)

    check("start")
    seen = pred.predict(tr, 4, 0.4).mean
    other = TrajectoryModel("gru", 5, 4, hidden=8, neighbours=2)
    members[0].load_state_dict(other.state_dict())  # in place
    check("load_state_dict")
    with torch.no_grad():
        members[1].head[-1].bias.add_(0.5)  # in place
    check("in-place edit")
    members[0].head[-1].weight = torch.nn.Parameter(torch.randn_like(members[0].head[-1].weight))
    check("new Parameter")
    members[1].displacement_scale = torch.tensor(2.5)
    check("new buffer")
    members[1].displacement_scale.data.fill_(1.7)  # behind the version counter: only its value tells
    check("scale edited through .data")
    members[1].neighbour_scale = 5.0
    check("scale attribute")
    pred.model.members[0] = TrajectoryModel("gru", 5, 4, hidden=8, neighbours=2).eval()
    check("member replaced")
    extra = TrajectoryModel("gru", 5, 4, hidden=8, neighbours=2).eval()
    with torch.no_grad():
        extra.head[-1].bias.add_(1.0)
    pred.model.members.append(extra)
    check("member appended")
    del pred.model.members[0]
    check("member removed")
    pred.model = TrajectoryModel("gru", 5, 4, hidden=8, neighbours=2).eval()
    check("model replaced")
    assert not np.allclose(seen, pred.predict(tr, 4, 0.4).mean)


def test_predictor_of_a_model_without_a_numpy_view() -> None:
    """Scale buffers that torch will not show to NumPy (bfloat16, a negative bit) are read with item()."""
    torch.manual_seed(4)
    model = TrajectoryModel("gru", 5, 4, hidden=8).eval().to(torch.bfloat16)
    out = NeuralPredictor(model, {"dt": 0.4}).predict([_track(0, 30)], 3, 0.4)
    assert np.all(np.isfinite(out.mean))
    odd = TrajectoryModel("gru", 5, 4, hidden=8).eval()
    odd.displacement_scale = torch.tensor(1 - 0.5j).conj().imag  # 0.5 with torch's negative bit set
    pred = NeuralPredictor(odd, {"dt": 0.4})
    first = pred.predict([_track(0, 30)], 3, 0.4).mean
    odd.displacement_scale = torch.tensor(0.25)
    assert not np.allclose(pred.predict([_track(0, 30)], 3, 0.4).mean, first)


def test_predictor_of_a_model_made_in_inference_mode() -> None:
    with torch.inference_mode():
        model = TrajectoryModel("gru", 5, 4, hidden=8).eval()
    pred = NeuralPredictor(model, {"dt": 0.4})
    out = pred.predict([_track(0, 30)], 4, 0.4)
    assert out.sources == ("gru",) and isinstance(pred._inference_model(), NumpyEnsemble)
    hist = torch.as_tensor(pred.histories([_track(0, 30)])[0], dtype=torch.float32)
    mean, _ = model.predict(hist - hist[:, -1:])
    np.testing.assert_allclose(out.mean[0], _track(0, 30).positions[-1] + mean[0].numpy(), rtol=1e-5)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.01, 100.0))
def test_covariance_positive_definite_for_any_input(seed: int, spread: float) -> None:
    gen = torch.Generator().manual_seed(seed)
    model = TrajectoryModel("gru", 4, 3, hidden=8)
    x = torch.randn(3, 4, 2, generator=gen) * spread
    _, cov = model.predict(x)
    det = cov[..., 0, 0] * cov[..., 1, 1] - cov[..., 0, 1] * cov[..., 1, 0]
    assert torch.all(cov[..., 0, 0] > 0) and torch.all(det > 0)


def test_features_are_backward_differences() -> None:
    p = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [3.0, 1.0], [6.0, 1.0]]])
    f = history_features(p, 2.0)
    assert f.shape == (1, 3, 4)
    torch.testing.assert_close(f[0, :, :2], torch.tensor([[1.0, 0.0], [2.0, 1.0], [3.0, 0.0]]) / 2)
    torch.testing.assert_close(f[0, :, 2:], torch.tensor([[-5.0, -1.0], [-3.0, 0.0], [0.0, 0.0]]) / 2)


def test_untrained_model_starts_at_constant_velocity() -> None:
    model = TrajectoryModel("gru", 5, 4, hidden=8)
    with torch.no_grad():
        model.head[-1].weight.zero_()
    x = torch.tensor([[[0.0, 0.0], [0.5, 0.1], [1.0, 0.2], [1.5, 0.3], [2.0, 0.4]]])
    mean, _ = model.predict(x)
    expected = torch.tensor([[2.0 + 0.5 * i, 0.4 + 0.1 * i] for i in range(1, 5)])
    torch.testing.assert_close(mean[0], expected)


def test_model_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="arch must be one of"):
        TrajectoryModel("transformer", 8, 12)
    with pytest.raises(ValueError, match="obs_length must be an integer >= 2"):
        TrajectoryModel("gru", 1, 12)
    with pytest.raises(ValueError, match=r"positions must have shape \(B, 8, 2\)"):
        TrajectoryModel("gru", 8, 12)(torch.zeros(2, 7, 2))
    with pytest.raises(ValueError, match="unknown model config keys"):
        build_model({"arch": "gru", "obs_length": 8, "pred_length": 12, "colour": 1})


# ----------------------------------------------------------------------------- losses
def test_losses_against_closed_forms() -> None:
    mean = torch.tensor([[[0.0, 0.0], [1.0, 1.0]]])
    target = torch.tensor([[[1.0, 0.0], [1.0, 3.0]]])
    chol = torch.tensor([[[[2.0, 0.0], [0.5, 1.0]], [[1.0, 0.0], [0.0, 0.5]]]])
    # eq. (13): (1/M) sum_i ||p - p_hat||^2 = 1 + 4
    assert float(mse_loss(mean, chol, target)) == pytest.approx(5.0)
    cov = (chol @ chol.transpose(-1, -2))[0].numpy()
    ref = -np.mean([multivariate_normal(mean[0, i].numpy(), cov[i]).logpdf(target[0, i].numpy()) for i in range(2)])
    assert float(gaussian_nll(mean, chol, target)) == pytest.approx(ref, rel=1e-5)
    assert float(displacement_nll(mean, chol, target)) == pytest.approx(1.5 + ref, rel=1e-5)
    assert get_loss("nll") is gaussian_nll
    with pytest.raises(ValueError, match="loss must be one of"):
        get_loss("l1")


# ----------------------------------------------------------------------------- calibration
def test_chi2_quantiles() -> None:
    for level in (0.5, 0.68, 0.95, 0.99):
        assert chi2_2dof_quantile(level) == pytest.approx(chi2.ppf(level, 2), rel=1e-12)
    with pytest.raises(ValueError, match="coverage level"):
        chi2_2dof_quantile(1.0)


def test_calibration_moves_coverage_to_target() -> None:
    rng = np.random.default_rng(0)
    n, steps = 4000, 3
    true_cov = np.array([[[1.0, 0.3], [0.3, 0.5]]]) * np.array([1.0, 4.0, 9.0])[:, None, None]
    chol = np.linalg.cholesky(true_cov)
    def draw(m: int) -> np.ndarray:
        return np.einsum("sij,msj->msi", chol, rng.standard_normal((m, steps, 2)))
    target = draw(n)
    mean = np.zeros_like(target)
    model_cov = np.broadcast_to(true_cov * np.array([0.3, 1.0, 2.5])[:, None, None], (n, steps, 2, 2))
    before = coverage(mean, model_cov, target, 0.95)
    assert before[0] < 0.7 and before[2] > 0.99
    scales = fit_covariance_scales(mean, model_cov, target, 0.95)
    np.testing.assert_allclose(scales, [1 / 0.3, 1.0, 1 / 2.5], rtol=0.1)
    fresh = draw(n)
    after = coverage(np.zeros_like(fresh), apply_scales(model_cov, scales), fresh, 0.95)
    assert np.all(np.abs(after - 0.95) < 0.015)
    assert np.all(np.abs(after - 0.95) < np.abs(before - 0.95))
    # Mahalanobis distance and NLL closed forms
    d2 = mahalanobis_sq(mean[:1], model_cov[:1], target[:1])
    inv = np.linalg.inv(model_cov[0])
    np.testing.assert_allclose(d2[0], np.einsum("si,sij,sj->s", target[0], inv, target[0]))
    nll = gaussian_nll_np(mean[:1], model_cov[:1], target[:1])[0]
    ref = [-multivariate_normal(np.zeros(2), model_cov[0, s]).logpdf(target[0, s]) for s in range(steps)]
    np.testing.assert_allclose(nll, ref)


# ----------------------------------------------------------------------------- training
def _curvy_recordings(n_rec: int, seed: int, dt: float = 0.4) -> list[Recording]:
    """Pedestrians turning at a constant rate: more predictable than constant velocity."""
    rng = np.random.default_rng(seed)
    recs = []
    for r in range(n_rec):
        segs = []
        for a in range(12):
            t = dt * np.arange(40)
            speed, omega, phi = rng.uniform(0.8, 1.4), rng.choice([-0.35, 0.35]), rng.uniform(0, 2 * np.pi)
            ang = phi + omega * t
            vel = speed * np.stack([np.cos(ang), np.sin(ang)], axis=1)
            pos = rng.uniform(0, 10, 2) + np.cumsum(vel * dt, axis=0) + rng.normal(0, 0.01, (40, 2))
            segs.append(Segment(a, t, pos))
        recs.append(Recording(f"curvy{r}", dt, tuple(segs)))
    return recs


def _tiny_config(**kw: object) -> TrainConfig:
    base = {"arch": "gru", "dt": 0.4, "obs_length": 6, "pred_length": 4, "hidden": 16, "epochs": 4,
            "batch_size": 64, "learning_rate": 3e-3, "neighbours": 2, "val_fraction": 0.25,
            "ensemble": 1, "augment": "rotate"}
    base.update(kw)
    return TrainConfig(**base)  # type: ignore[arg-type]


def test_split_is_by_recording() -> None:
    recs = _curvy_recordings(4, 1)
    train, val = split_by_recording(recs, 0.25, 10, seed=0)
    assert len(val) == 1 and len(train) == 3
    assert not {r.name for r in train} & {r.name for r in val}


def test_short_training_lowers_validation_loss_and_is_deterministic() -> None:
    recs = _curvy_recordings(4, 2)
    a = train_model(recs, _tiny_config(seed=3), progress=False)
    tr = a.metadata["training"]
    assert tr["best_val_loss"] < tr["initial_val_loss"] - 0.1
    assert tr["validation"] and not set(tr["validation"]) & set(tr["data"])
    b = train_model(recs, _tiny_config(seed=3), progress=False)
    for key, value in a.model.state_dict().items():
        assert torch.equal(value, b.model.state_dict()[key]), key
    assert a.history == b.history
    scales = a.metadata["calibration"]["scales"]
    assert len(scales) == 4 and all(s > 0 for s in scales)
    assert a.metadata["calibration"]["coverage_after"] == pytest.approx(0.95, abs=0.03)


def test_training_neighbours_are_taken_at_the_last_observed_step() -> None:
    """Neighbours after the last observed step would leak the future into training."""
    from riskmpc.prediction.neural.train import _samples

    recs = _curvy_recordings(1, 4)
    s = _samples(recs, 6, 4, 3, 1, None, np.random.default_rng(0))
    ref = make_samples(recs, 6, 4, neighbours=3)
    np.testing.assert_array_equal(s.neighbours, ref.neighbours)
    t_last = s.times[:, 5]
    # the nearest neighbour of window 0 at its last observed time is one of the recording's agents there
    k = int(round(t_last[0] / 0.4))
    at_k = np.array([seg.positions[k] for seg in recs[0].segments])
    assert np.min(np.linalg.norm(at_k - s.neighbours[0, 0, 1], axis=1)) < 1e-12


def test_training_errors() -> None:
    with pytest.raises(ValueError, match="needs at least one recording"):
        train_model([], _tiny_config())
    with pytest.raises(ValueError, match="split by recording"):
        train_model(_curvy_recordings(1, 0), _tiny_config(), progress=False)
    with pytest.raises(ValueError, match="TrainConfig.augment"):
        _tiny_config(augment="mirror")


# ----------------------------------------------------------------------------- checkpoints
def _small_model() -> tuple[TrajectoryModel, dict]:
    torch.manual_seed(1)
    model = TrajectoryModel("lstm", 5, 4, hidden=8, displacement_scale=0.25, neighbours=3)
    meta = {"dt": 0.4, "calibration": {"scales": [1.0, 1.5, 2.0, 2.5]}, "training": {"data": ["x"]}}
    return model, meta


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    model, meta = _small_model()
    path = save_checkpoint(tmp_path / "sub" / "m.pt", model, meta)
    blob = torch.load(path, weights_only=True)
    assert blob["metadata"]["model"]["arch"] == "lstm" and "torch" in blob["metadata"]["versions"]
    loaded, meta2 = load_checkpoint(path)
    x = torch.randn(3, 5, 2)
    nb = torch.randn(3, 3, 2, 2)
    torch.testing.assert_close(loaded(x, nb)[0], model.eval()(x, nb)[0])
    assert meta2["dt"] == 0.4 and meta2["calibration"]["scales"] == [1.0, 1.5, 2.0, 2.5]
    assert meta2["obs_length"] == 5 and meta2["pred_length"] == 4


def test_invalid_checkpoints_name_the_file(tmp_path: Path) -> None:
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"this is not a checkpoint")
    with pytest.raises(ValueError, match=r"junk\.pt is not a valid riskmpc model checkpoint"):
        load_checkpoint(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(ValueError, match=r"other\.pt is not a valid riskmpc model checkpoint: expected a dict"):
        load_checkpoint(other)
    model, meta = _small_model()
    path = save_checkpoint(tmp_path / "m.pt", model, meta)
    blob = torch.load(path, weights_only=True)
    blob["state_dict"].pop("head.0.weight")
    torch.save(blob, tmp_path / "broken.pt")
    with pytest.raises(ValueError, match=r"broken\.pt .*weights do not match"):
        load_checkpoint(tmp_path / "broken.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ValueError, match=r"truncated\.pt"):
        load_checkpoint(truncated)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="plain data"):
        save_checkpoint(tmp_path / "bad.pt", model, {"dt": 0.4, "obj": object()})


# ----------------------------------------------------------------------------- predictor
def _predictor() -> NeuralPredictor:
    model, meta = _small_model()
    return NeuralPredictor(model.eval(), meta)


def _track(i: int, n: int, dt: float = 0.1, v: tuple[float, float] = (1.0, 0.0), t0: float = 0.0) -> Track:
    t = t0 + dt * np.arange(n)
    return Track(id=i, times=t, positions=np.stack([v[0] * t, v[1] * t + i], axis=1))


def test_predictor_mixed_track_lengths_and_fallback() -> None:
    pred = _predictor()
    assert isinstance(pred, Predictor)
    tracks = [_track(0, 30), _track(1, 1), _track(2, 3), _track(3, 17, dt=0.25), _track(4, 2, dt=1.0)]
    out = pred.predict(tracks, horizon=6, dt=0.15)
    assert out.mean.shape == (5, 6, 2) and out.cov.shape == (5, 6, 2, 2)
    # history needs (h - 1) * 0.4 s = 1.6 s of track
    assert out.sources == ("lstm", FALLBACK_SOURCE, FALLBACK_SOURCE, "lstm", FALLBACK_SOURCE)
    assert out.ids == (0, 1, 2, 3, 4)
    assert np.all(np.linalg.eigvalsh(out.cov) > 0)
    np.testing.assert_allclose(out.cov, np.swapaxes(out.cov, -1, -2))
    assert pred.predict([], 5, 0.1).mean.shape == (0, 5, 2)


def test_predictor_replaces_only_the_non_finite_rows() -> None:
    """A network output that is non-finite in one row (or not positive definite in another) sends just those
    rows to the fallback; the other rows are the network's prediction, unchanged."""
    pred = _predictor()
    tracks = [_track(0, 30), _track(1, 25), _track(2, 28, v=(0.3, 0.8)), _track(3, 26)]
    clean = pred.predict(tracks, 4, 0.4)
    network = pred._network

    def broken(hist: np.ndarray, nb: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        offsets, covs = network(hist, nb, mask)
        offsets, covs = offsets.copy(), covs.copy()
        offsets[1, 2, 0] = math.nan
        covs[3, 0] = [[1.0, 2.0], [2.0, 1.0]]  # symmetric, not positive definite
        return offsets, covs

    pred._network = broken  # type: ignore[method-assign]
    out = pred.predict(tracks, 4, 0.4)
    assert out.sources == ("lstm", FALLBACK_SOURCE, "lstm", FALLBACK_SOURCE)
    for i in (0, 2):
        np.testing.assert_array_equal(out.mean[i], clean.mean[i])
        np.testing.assert_array_equal(out.cov[i], clean.cov[i])
    fallback = pred.fallback.predict([tracks[1], tracks[3]], 4, 0.4)
    np.testing.assert_allclose(out.mean[[1, 3]], fallback.mean)


def test_predictor_non_finite_output_falls_back() -> None:
    pred = _predictor()
    with torch.no_grad():
        pred.model.cov_head[-1].bias.fill_(float("nan"))
    out = pred.predict([_track(0, 30), _track(1, 25)], 4, 0.4)
    assert out.sources == (FALLBACK_SOURCE, FALLBACK_SOURCE)
    assert np.all(np.isfinite(out.mean))
    # a non-finite recurrent weight, as torch sees it (0 * inf = NaN at the first step from h_0 = 0)
    for arch, value in (("gru", math.inf), ("gru", math.nan), ("lstm", math.inf)):
        torch.manual_seed(2)
        model = TrajectoryModel(arch, 5, 4, hidden=6).eval()
        with torch.no_grad():
            model.encoder.weight_hh_l0[0, 0] = value
        hist = torch.as_tensor(np.stack([_track(0, 30).positions[-5:]]), dtype=torch.float32)
        assert not torch.all(torch.isfinite(model.predict(hist - hist[:, -1:])[0]))
        corrupt = NeuralPredictor(model, {"dt": 0.4}).predict([_track(0, 30)], 4, 0.4)
        assert corrupt.sources == (FALLBACK_SOURCE,), (arch, value)
    # absurd input (a neighbour 1e25 m away): the network overflows float32, the rows fall back, no warning
    torch.manual_seed(0)
    social = NeuralPredictor(EnsembleModel([TrajectoryModel("gru", 4, 5, hidden=8, neighbours=2).eval()
                                            for _ in range(2)]), {"dt": 0.4})
    t = 0.4 * np.arange(6)
    far = [Track(id=0, times=t, positions=np.c_[t, t]), Track(id=1, times=t, positions=np.c_[t, -t] * 1e25)]
    out = social.predict(far, 4, 0.4)
    assert FALLBACK_SOURCE in out.sources and np.all(np.isfinite(out.cov))


def test_predictor_time_mapping() -> None:
    pred = _predictor()
    tr = [_track(0, 30), _track(1, 30, v=(0.0, -0.5))]
    native = pred.predict(tr, 4, 0.4)
    # the model's own grid: identical; a finer grid interpolates the same curve
    fine = pred.predict(tr, 8, 0.2)
    np.testing.assert_allclose(fine.mean[:, 1::2], native.mean, atol=1e-9)
    np.testing.assert_allclose(fine.cov[:, 1::2], native.cov, atol=1e-12)
    np.testing.assert_allclose(fine.mean[:, 0], 0.5 * (native.mean[:, 0] + np.stack([t.last_position for t in tr])))
    # a longer horizon extrapolates with growing covariance
    long = pred.predict(tr, 8, 0.4)
    np.testing.assert_allclose(long.mean[:, :4], native.mean)
    det = np.linalg.det(long.cov)
    assert np.all(np.diff(det[:, 3:], axis=1) > 0)
    # now later than the last stamp shifts along the prediction
    shifted = pred.predict(tr, 3, 0.4, now=float(tr[0].times[-1]) + 0.4)
    np.testing.assert_allclose(shifted.mean, native.mean[:, 1:4], atol=1e-9)
    # a little off the model's grid: interpolated between its outputs, not the outputs themselves
    off = pred.predict(tr, 3, 0.4, now=float(tr[0].times[-1]) + 0.04)
    np.testing.assert_allclose(off.mean, 0.9 * native.mean[:, :3] + 0.1 * native.mean[:, 1:4], atol=1e-9)
    # rows that ask for different times each get their own (the shared-times shortcut must not apply)
    gen = np.random.default_rng(2)
    offsets = gen.normal(0.0, 1.0, (3, 4, 2))
    covs = np.tile(np.eye(2), (3, 4, 1, 1)) * gen.uniform(0.1, 1.0, (3, 4, 1, 1))
    tau = np.array([[0.4, 0.8], [0.2, 0.6], [0.4, 0.8]])
    both = pred._map_times(offsets, covs, tau)
    for i in range(3):
        one = pred._map_times(offsets[i : i + 1], covs[i : i + 1], tau[i : i + 1])
        np.testing.assert_array_equal(both[0][i], one[0][0])
        np.testing.assert_array_equal(both[1][i], one[1][0])
    np.testing.assert_allclose(both[0][1], 0.5 * offsets[1, :2] + 0.5 * np.vstack([np.zeros(2), offsets[1, :1]]))
    with pytest.raises(ValueError, match="horizon must be a positive integer"):
        pred.predict(tr, 0, 0.4)
    with pytest.raises(ValueError, match="dt must be a positive finite number"):
        pred.predict(tr, 3, math.nan)


def test_predictor_neighbours_follow_tracks() -> None:
    pred = _predictor()
    tracks = [_track(0, 30), _track(1, 30), _track(2, 1, t0=2.9), _track(3, 1, t0=0.0)]
    nb, mask = pred.neighbour_inputs(tracks, np.array([0]))  # track 3 ended long ago: not a neighbour
    assert mask[0].tolist() == [True, True, False]
    np.testing.assert_allclose(nb[0, 0, 1], tracks[1].last_position)
    np.testing.assert_allclose(nb[0, 0, 0], tracks[1].last_position - [0.4, 0.0])
    np.testing.assert_allclose(nb[0, 1, 0], nb[0, 1, 1])  # a one-point track has no displacement
    for bad in ([0.7], [4], [-1], [[0]]):
        with pytest.raises(ValueError, match="rows must"):
            pred.neighbour_inputs(tracks, np.array(bad))


def test_neighbours_from_histories_equal_the_interpolated_ones() -> None:
    """Tracks seen together from the start (one sensor): the neighbours read from the histories' last two
    points are those interpolated from the tracks, and the prediction is that of the tracks one by one."""
    from riskmpc.prediction.neural.predictor import _TrackTable

    pred = _predictor()
    rng = np.random.default_rng(3)
    t = 0.13 * np.arange(25)
    tracks = [Track(id=i, times=t, positions=np.cumsum(rng.normal(0.0, 0.2, (t.size, 2)), axis=0) + 3 * i)
              for i in range(6)]
    table = _TrackTable(tracks)
    assert table.uniform
    rows = np.arange(len(tracks))
    hist, ok = pred._histories(table, rows)
    assert np.all(ok)
    fast = pred._neighbours(table, rows, hist)
    general = pred.neighbour_inputs(tracks, rows)
    np.testing.assert_allclose(fast[0], general[0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(fast[1], general[1])
    together = pred.predict(tracks, 5, 0.13)
    alone = pred.predict_rows(tracks, [2], 5, 0.13)  # the general path (rows given)
    np.testing.assert_allclose(together.mean[2], alone.mean[0], rtol=0, atol=1e-6)  # float32 batches of 6 and 1


@pytest.mark.parametrize("stamp_dt", [0.4, 0.4 * (1 + 1e-7), 0.3])
def test_histories_on_the_model_grid_are_the_tracks_positions(stamp_dt: float) -> None:
    """Tracks stamped at the model's rate (dt_m = 0.4 s here, with the round-off of accumulated stamps), of
    different lengths: the histories are the last h positions themselves and the prediction is the general
    path's (interpolation, ``predict_rows`` with rows); stamps off that grid (1e-7 relative, another rate) or
    not shared by every track take the general path."""
    from riskmpc.prediction.neural.predictor import _TrackTable

    pred = _predictor()
    h = pred.obs_length
    rng = np.random.default_rng(5)
    t = np.cumsum(np.full(14, stamp_dt)) + 0.1  # accumulated: not exactly k dt
    tracks = [Track(id=i, times=t[i:], positions=np.cumsum(rng.normal(0.0, 0.3, (t.size - i, 2)), axis=0))
              for i in range(4)]
    grid = pred._grid_histories(tracks)
    rows = np.arange(4)
    hist, ok = pred._histories(_TrackTable(tracks), rows)  # interpolated
    assert np.all(ok)
    if stamp_dt != 0.4:
        assert grid is None
        return
    assert grid is not None and grid[1] == t[-1]
    for i, tr in enumerate(tracks):
        np.testing.assert_array_equal(grid[0][i], tr.positions[-h:])
        np.testing.assert_allclose(grid[0][i], hist[i], rtol=0, atol=1e-9)
    now = t[-1] + 0.05
    fast, general = pred.predict(tracks, 6, 0.3, now=now), pred.predict_rows(tracks, rows, 6, 0.3, now=now)
    np.testing.assert_allclose(fast.mean, general.mean, rtol=0, atol=1e-6)
    np.testing.assert_allclose(fast.cov, general.cov, rtol=1e-5, atol=1e-9)
    assert fast.sources == general.sources == ("lstm",) * 4
    # the same tracks stamped in seconds since 1970 (stamps ~2.4e-7 s apart in float64): still the grid path
    epoch = [Track(id=tr.id, times=tr.times + 1.7e9, positions=tr.positions) for tr in tracks]
    on_epoch = pred._grid_histories(epoch)
    assert on_epoch is not None
    np.testing.assert_array_equal(on_epoch[0], grid[0])
    # one track whose last stamp differs: no shared grid
    moved = [*tracks[:3], Track(id=3, times=t[3:] + 0.01, positions=tracks[3].positions)]
    assert pred._grid_histories(moved) is None
    short = [*tracks[:3], Track(id=3, times=t[-2:], positions=tracks[3].positions[-2:])]
    assert pred._grid_histories(short) is None


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 6))
def test_track_table_interpolates_like_np_interp(seed: int, tracks: int) -> None:
    """``_TrackTable.at`` (all tracks padded into one array, per-row query times) equals np.interp of every
    track alone, bit for bit, inside, at and beyond the ends of tracks of any lengths (one stamp included)."""
    from riskmpc.prediction.neural.predictor import _TrackTable

    rng = np.random.default_rng(seed)
    common = np.cumsum(rng.uniform(0.05, 0.5, rng.integers(1, 12)))
    trs = []
    for i in range(tracks):
        times = common if rng.random() < 0.6 else np.cumsum(rng.uniform(0.05, 0.5, rng.integers(1, 12)))
        trs.append(Track(id=i, times=times, positions=rng.normal(0.0, 2.0, (times.size, 2))))
    table = _TrackTable(trs)
    query = np.sort(rng.uniform(-0.5, 6.0, (tracks, 7)), axis=1)
    rows = rng.permutation(tracks)[: rng.integers(1, tracks + 1)]
    values = table.at(rows, query[rows])
    assert values.shape == (rows.size, 7, 2)
    for g, i in enumerate(rows):
        tr = trs[int(i)]
        ref = np.column_stack([np.interp(query[i], tr.times, tr.positions[:, d]) for d in (0, 1)])
        np.testing.assert_allclose(values[g], ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(table.at(np.array([i]), query[i])[0], values[g])  # alone: the same bits
    np.testing.assert_array_equal(table.last_position, np.stack([tr.positions[-1] for tr in trs]))
    # one query for all rows: tracks with the same stamps share their weights (``uniform``), same bits
    shared = table.at(rows, query[0])
    general = _TrackTable(trs)
    general.uniform = False
    np.testing.assert_array_equal(shared, general.at(rows, query[0]))
    for g, i in enumerate(rows):
        tr = trs[int(i)]
        ref = np.column_stack([np.interp(query[0], tr.times, tr.positions[:, d]) for d in (0, 1)])
        np.testing.assert_allclose(shared[g], ref, rtol=1e-12, atol=1e-12)


def test_predictor_matches_training_windows() -> None:
    """Tracks of everyone in view give the same means as the training windows (history and neighbours)."""
    rec = _curvy_recordings(1, 5)[0]
    model, _ = _small_model()
    model.eval()
    s = make_samples(rec, 5, 4, neighbours=3)
    direct_mean, _ = predict_windows(model, s)
    i = 40
    t_last = s.times[i, 4]
    tracks = []
    for seg in rec.segments:
        sel = seg.times <= t_last + 1e-9
        tracks.append(Track(id=seg.agent_id, times=seg.times[sel][-5:], positions=seg.positions[sel][-5:]))
    out = NeuralPredictor(model, {"dt": 0.4}).predict(tracks, 4, 0.4)
    j = [bool(np.allclose(t.positions, s.windows[i, :5])) for t in tracks].index(True)
    np.testing.assert_allclose(out.mean[j], direct_mean[i], atol=1e-4)


# ----------------------------------------------------------------------------- shipped models
@pytest.mark.parametrize(("protocol", "dt"), [("benchmark", 0.4), ("planner", 0.15)])
def test_shipped_models_load(protocol: str, dt: float) -> None:
    for kind in ("pt", "npz"):
        path = shipped_model_path(protocol, kind)
        assert path.is_file() and path.stat().st_size < 2_000_000
    pred = NeuralPredictor.shipped(protocol)
    assert pred.model_dt == pytest.approx(dt) and pred.pred_length == 12
    assert pred.metadata["calibration"]["fitted_on"]
    tracks = [_track(0, 40, dt=dt), _track(1, 40, dt=dt, v=(0.5, 0.5)), _track(2, 1)]
    out = pred.predict(tracks, 12, dt)
    assert out.sources[2] == FALLBACK_SOURCE and out.sources[0] == pred.source == "gru"
    assert np.all(np.linalg.eigvalsh(out.cov) > 0)
    # a walker at 1 m/s is predicted to keep walking roughly the same way
    assert 0.5 * 12 * dt < out.mean[0, -1, 0] - tracks[0].last_position[0] < 1.5 * 12 * dt
    # the NumPy forward pass the predictor runs gives the torch ensemble's numbers (social pooling included)
    assert isinstance(pred._inference_model(), NumpyEnsemble)
    torch_pred = NeuralPredictor.from_checkpoint(shipped_model_path(protocol))
    torch_pred._fast_of, torch_pred._fast = ModelFingerprint(torch_pred.model), None
    crowd = [_track(i, 40, dt=dt, v=(0.3 * math.cos(i), 0.3 * math.sin(i))) for i in range(8)]
    want, got = torch_pred.predict(crowd, 12, dt), pred.predict(crowd, 12, dt)
    np.testing.assert_allclose(got.mean, want.mean, rtol=0, atol=1e-5)
    np.testing.assert_allclose(got.cov, want.cov, rtol=1e-4, atol=1e-8)
    with pytest.raises(ValueError, match="protocol must be one of"):
        NeuralPredictor.shipped("fast")


def test_shipped_weights_predict_as_the_shipped_checkpoints_bit_for_bit(tmp_path) -> None:
    """The planner loads the shipped .npz (no torch); it must be the .pt's model: the same predictions, every
    bit, on tracks of any layout (a stale .npz after retraining fails here). A weights file that is not one
    is refused naming the file."""
    rng = np.random.default_rng(3)
    for protocol in PROTOCOLS:
        torch_model = NeuralPredictor.from_checkpoint(shipped_model_path(protocol))
        weights = NeuralPredictor.shipped(protocol)
        assert weights.model is None and torch_model.model is not None
        assert weights.metadata["dt"] == torch_model.metadata["dt"]
        np.testing.assert_array_equal(weights.scales, torch_model.scales)
        dtm = torch_model.model_dt
        tracks = [Track(id=i, times=np.arange(n) * dtm + rng.uniform(0, dtm),
                        positions=np.cumsum(rng.normal(0, 0.1, (n, 2)), 0) + rng.uniform(-5, 5, 2), radius=0.3)
                  for i, n in enumerate(rng.integers(1, 16, size=25))]
        for horizon, dt in ((12, dtm), (25, 0.15)):
            a = torch_model.predict(tracks, horizon, dt, now=float(max(t.times[-1] for t in tracks)))
            b = weights.predict(tracks, horizon, dt, now=float(max(t.times[-1] for t in tracks)))
            np.testing.assert_array_equal(a.mean, b.mean)
            np.testing.assert_array_equal(a.cov, b.cov)
            assert a.sources == b.sources
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="bad.npz: not a riskmpc weights file"):
        NeuralPredictor.from_checkpoint(bad)
    np.savez(tmp_path / "old.npz", header=np.array('{"format": 0}'))
    with pytest.raises(ValueError, match="weights format 0"):
        NeuralPredictor.from_weights(tmp_path / "old.npz")


LEAN = """
import importlib.abc, sys
class Blocked(importlib.abc.MetaPathFinder):  # a plain `pip install riskmpc`: no torch, no matplotlib
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in ("torch", "matplotlib"):
            raise ImportError(f"{name} is not installed")
sys.meta_path.insert(0, Blocked())
from riskmpc import Observation, Planner, RobotState, Track
from riskmpc.config import planner_config
track = Track(id=1, times=[0.15 * i for i in range(12)], positions=[[3.0, -2.0 + 0.15 * i] for i in range(12)],
              radius=0.3)
for kind in ("cv", "none", "neural"):
    result = Planner(planner_config({}, predictor={"type": kind})).plan(
        Observation(time=1.65, robot=RobotState(0, 0, 0), goal=(5, 0), tracks=[track]))
    print(kind, result.status.value, result.prediction.sources[0])
print("imported:", sorted({m.split(".")[0] for m in sys.modules} & {"torch", "matplotlib"}))
"""


@pytest.mark.slow
def test_a_lean_install_plans_with_every_predictor_without_torch_or_matplotlib() -> None:
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", LEAN], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.strip().splitlines()
    assert lines[-1] == "imported: []"
    assert [line.split()[0] for line in lines[:3]] == ["cv", "none", "neural"]
    assert lines[2].split()[2] == "gru"  # the network's prediction, not the fallback
