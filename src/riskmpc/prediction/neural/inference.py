"""Inference of a trained model without torch: the forward pass of ``TrajectoryModel.predict`` /
``EnsembleModel.predict`` (eq. (10)-(14), mixture moments of the ensemble) without torch's per-call overhead.

A planning step predicts ~10 obstacles: every layer of the network is then a product of a few thousand
numbers, and torch spends most of its time dispatching (~70 calls of 5-20 us for the shipped 2-member GRU,
0.85 ms alone and ~1.3 ms inside the closed loop). ``NumpyEnsemble`` copies the weights once into float32
arrays stacked over the members, (M, in, out) per layer, and runs the same arithmetic in one of two ways:

* compiled (``fused``: every GRU ensemble, the shipped models included): the whole pass in one numba kernel
  (``_gru_forward``; the kernels are in ``riskmpc.prediction.neural.fused``), from the histories to the
  mixture's moments;
* in NumPy (LSTM and MLP encoders, or ``fused = False``): one NumPy call per operation for all members at
  once (``numpy.matmul`` over the member axis).

The numbers are those of the torch model up to float32 rounding (tested for every architecture, depth, social
pooling and ensemble size, and the two ways against each other); the model stays the source of truth and
training never sees this class.

Exact rewritings used by both (each is an identity in real arithmetic, and scaling by 0.5 is exact in floating
point): the logistic gates sigma(x) = (1 + tanh(x / 2)) / 2, with the 1/2 folded into the gate weights; the
members' input scales (features / displacement_scale, neighbour features / their scales) folded into the
first weights, their output scales into the mean head's last layer and the Cholesky shift into its biases;
the first recurrent step from h_0 = 0 without hidden products (when every hidden weight is finite: torch's
0 * inf is NaN, and a corrupt model must give non-finite rows).

The compiled pass. Its weights are laid out once (``_Fused``, read-only: one compiled specialisation, made
when ``NeuralPredictor`` is built): per layer and member the GRU's gate columns [r, z, n] side by side, the
heads' second layer padded with zero columns to whole vectors. A call takes float64 positions and centres them
on each row's last point itself (``predict_centred``: the float32 inputs ``NeuralPredictor`` would have made in
NumPy, without the intermediate arrays), then per member runs the recurrence for all rows at once, the social
encoder on all rows' neighbours at once and the heads, and finally the mixture. Every product is one loop nest
(``_gemm``): two rows and four input units at a time, the sums taken in input order, the inner loop over
contiguous output units, which LLVM vectorises; the ~6 MFLOP of the shipped model at 10 obstacles take about
0.1 ms on one core (0.3 ms in NumPy, whose ~130 calls cost ~1 us each whatever they compute). tanh and softplus
are computed without libm calls, so that their loops vectorise too: tanh in float32 (``_tanh``, within 1.5 ulp;
NumPy's own is within 1.4) and softplus in float64 rounded to float32 (``_softplus``, correctly rounded but
for rare ties; the NumPy pass uses it as well). No BLAS is involved, so the compiled pass needs no thread limit.

BLAS threads (NumPy pass): OpenBLAS multiplies an (m, k) by a (k, n) matrix on one thread while m n k < 2^18
and spreads larger products over all cores, which for these sizes only adds waiting (with other processes on
the cores a 60-obstacle prediction took 15-40 ms instead of 1.6 ms). Batches large enough to cross that
threshold in any layer (``rows_single_thread``: 10 obstacles for the shipped planner model) run under a
one-thread BLAS limit (threadpoolctl; a process-wide setting while any such call lasts, restored when the last
one ends). Within the NumPy pass, at these sizes a call costs ~2.5x more on a column slice of an array than on
a contiguous one, so the GRU's gates [r, z] and its candidate n are separate products, the input parts of all
steps are computed up front, time-major, and every array of the recurrence is contiguous.
"""
from __future__ import annotations

import contextlib
import json
import threading
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from riskmpc.kernels import frozen
from riskmpc.prediction.neural.constants import CHOL_EPS, CHOL_SHIFT, HISTORY_FEATURES, NEIGHBOUR_FEATURES
from riskmpc.prediction.neural.fused import _gru_forward, _mixture

if TYPE_CHECKING:  # torch only where a model is copied: loading weights (``NumpyEnsemble.load``) needs none
    import torch

    from riskmpc.prediction.neural.models import AnyModel

__all__ = ["WEIGHTS_FORMAT", "NumpyEnsemble"]

#: the version of the weights file ``NumpyEnsemble.save`` writes (``load`` refuses another)
WEIGHTS_FORMAT = 1
_SCALARS = ("arch", "obs_length", "pred_length", "neighbours", "cv_residual", "members", "hidden", "layers",
            "rows_single_thread")

F32 = np.float32
_NO_NEIGHBOURS = frozen(np.zeros((0, 0, 2, 2)))  # the compiled pass's neighbours (and mask) when there are none
_NO_MASK = frozen(np.zeros((0, 0), dtype=np.bool_), np.bool_)
_EPS32 = F32(CHOL_EPS)
_GEMM_ONE_THREAD = 1 << 18  # OpenBLAS: m n k below this (4 x 65536) runs on the calling thread
_BLAS: Any = None  # threadpoolctl's controller of the loaded BLAS libraries, made on first use
_LIMIT_LOCK = threading.Lock()
_limit_depth = 0  # calls inside the one-thread limit, over all threads
_limiter: Any = None


@contextlib.contextmanager
def _blas_one_thread() -> Iterator[None]:
    """A context in which the BLAS libraries loaded in this process (NumPy's) use one thread. The limit is
    process-wide: the first of overlapping contexts (from several threads) sets it and the last one restores
    the original thread counts."""
    global _BLAS, _limit_depth, _limiter
    with _LIMIT_LOCK:
        if _BLAS is None:
            from threadpoolctl import ThreadpoolController

            _BLAS = ThreadpoolController().select(user_api="blas")
        if _limit_depth == 0:
            _limiter = _BLAS.limit(limits=1)
        _limit_depth += 1
    try:
        yield
    finally:
        with _LIMIT_LOCK:
            _limit_depth -= 1
            if _limit_depth == 0:
                _limiter.restore_original_limits()
                _limiter = None


def _layers(module: torch.nn.Module | None) -> list[torch.nn.Module]:
    import torch

    assert isinstance(module, torch.nn.Sequential)
    return list(module)


def _arr(t: torch.Tensor) -> np.ndarray:
    import torch

    return t.detach().to(torch.float32).cpu().numpy().copy()


def _stack_linear(layers: list[torch.nn.Module], col_scale: list[np.ndarray] | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """nn.Linear of every member -> weights (M, in, out) for ``x @ W`` (input columns scaled by
    ``col_scale[m]``) and biases (M, 1, out)."""
    import torch

    ws, bs = [], []
    for k, lin in enumerate(layers):
        assert isinstance(lin, torch.nn.Linear)
        w = _arr(lin.weight).T  # (in, out)
        if col_scale is not None:
            w = w * col_scale[k][:, None]
        ws.append(w)
        bs.append(_arr(lin.bias)[None, :])
    return np.ascontiguousarray(np.stack(ws), dtype=F32), np.ascontiguousarray(np.stack(bs), dtype=F32)


def _f32(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=F32)


class _Recurrent(NamedTuple):
    """One recurrent layer of every member: input weights (M, in, .) and biases (M, 1, .), hidden weights
    (M, h, .) per block of gates ([r z], [n] for a GRU; [i f g o] for an LSTM) and the GRU's b_hn (M, 1, h)
    (an LSTM's: zeros (M, 1, 4h), unused), the logistic gates' rows halved; ``hh_finite``: every hidden weight
    is finite (a first step from h_0 = 0 may then skip the hidden products: 0 * inf is NaN in torch)."""

    w_ih: list[np.ndarray]
    b_i: list[np.ndarray]
    w_hh: list[np.ndarray]
    b_hn: np.ndarray
    hh_finite: bool


class _Fused(NamedTuple):
    """The weights of a GRU ensemble laid out for ``_gru_forward`` (read-only, C-contiguous float32): per layer
    and member the input weights (M, 4, 3h) of the first layer and (L-1, M, h, 3h) of the others, the hidden
    weights (L, M, h, 3h), columns [r, z, n] (the logistic gates' halved), the input-side biases (L, M, 3h), the
    candidate's b_hn (L, M, h) and whether each layer's hidden weights are finite (L,); the social encoder's
    two layers (M, 5, h), (M, h), (M, h, h), (M, h) (zero-width without neighbours); the heads' first layer
    (M, code, 2h), (M, 2h) and their block-diagonal second one (M, 2h, 5 N_p + pad), (M, 5 N_p + pad), padded
    with zero columns to a multiple of 16; the CV residual's step numbers (N_p,) and the members' displacement
    scales (M,)."""

    w_in0: np.ndarray
    w_in: np.ndarray
    b_in: np.ndarray
    w_hh: np.ndarray
    b_hn: np.ndarray
    hh_finite: np.ndarray
    soc_w1: np.ndarray
    soc_b1: np.ndarray
    soc_w2: np.ndarray
    soc_b2: np.ndarray
    head_w1: np.ndarray
    head_b1: np.ndarray
    head_w2: np.ndarray
    head_b2: np.ndarray
    steps: np.ndarray
    scale: np.ndarray


def _weight_shapes(header: dict[str, Any]) -> dict[str, tuple[int, ...]]:
    """The shape of every array of a weights file with this header (``NumpyEnsemble.save``)."""
    m, h, p = header["members"], header["hidden"], header["pred_length"]
    code = 2 * h if header["neighbours"] else h  # the history code, and the neighbours' beside it
    shapes: dict[str, tuple[int, ...]] = {
        "scale": (m,), "steps": (p, 1), "head1_w": (m, code, 2 * h), "head1_b": (m, 1, 2 * h),
        "head2_w": (m, 2 * h, 5 * p), "head2_b": (m, 1, 5 * p),
    }
    if header["arch"] in ("gru", "lstm"):
        widths = [2 * h, h] if header["arch"] == "gru" else [4 * h]
        if len(header["rnn"]) != header["layers"] or any(r.get("blocks") != len(widths) for r in header["rnn"]):
            raise KeyError("rnn")
        for i in range(header["layers"]):
            for j, w in enumerate(widths):
                shapes[f"rnn{i}_w_ih{j}"] = (m, HISTORY_FEATURES if i == 0 else h, w)
                shapes[f"rnn{i}_b_i{j}"] = (m, 1, w)
                shapes[f"rnn{i}_w_hh{j}"] = (m, h, w)
            shapes[f"rnn{i}_b_hn"] = (m, 1, widths[-1])
    else:
        for i in range(header["mlp"]):
            shapes[f"mlp{i}_w"] = (m, (header["obs_length"] - 1) * HISTORY_FEATURES if i == 0 else h, h)
            shapes[f"mlp{i}_b"] = (m, 1, h)
    if header["neighbours"]:
        shapes.update({"social0_w": (m, NEIGHBOUR_FEATURES, h), "social0_b": (m, 1, h), "social1_w": (m, h, h),
                       "social1_b": (m, 1, h)})
    return shapes


def _check_weights(path: Path, header: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    """ValueError naming ``path`` unless the header's architecture is complete and valid and every array it
    implies is there, float32 and of its shape (the kernels do no bounds checks: a wrong shape must not
    reach them)."""
    for key in (*_SCALARS, "rnn", "mlp", "social", "metadata"):
        if key not in header:
            raise ValueError(f"{path}: the weights file's header lacks {key!r}")
    ints = ("obs_length", "pred_length", "neighbours", "members", "hidden", "layers", "rows_single_thread", "mlp",
            "social")
    for key in ints:
        v = header[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < (0 if key in ("neighbours", "mlp", "social") else 1):
            raise ValueError(f"{path}: the weights file's header has {key} = {v!r}")
    if header["arch"] not in ("gru", "lstm", "mlp") or not isinstance(header["rnn"], list) \
            or not isinstance(header["metadata"], dict) or header["obs_length"] < 2:
        raise ValueError(f"{path}: the weights file's header names no valid architecture "
                         f"(arch {header['arch']!r}, obs_length {header['obs_length']!r})")
    try:
        shapes = _weight_shapes(header)
    except (KeyError, TypeError, AttributeError):
        raise ValueError(f"{path}: the weights file's header has an invalid 'rnn' list {header['rnn']!r}") from None
    for name, shape in shapes.items():
        a = arrays.get(name)
        if a is None:
            raise ValueError(f"{path}: the weights file lacks the array {name!r}")
        if a.dtype != F32 or a.shape != shape:
            raise ValueError(f"{path}: {name} has shape {a.shape} and dtype {a.dtype}, the architecture of its header"
                             f" ({header['arch']}, hidden {header['hidden']}, {header['members']} members) needs"
                             f" {shape} float32")
    extra = sorted(set(arrays) - set(shapes))
    if extra:
        raise ValueError(f"{path}: the weights file holds arrays its header does not name: {', '.join(extra)}")


class NumpyEnsemble:
    """A ``TrajectoryModel`` or an ``EnsembleModel`` of them, for inference without torch; see the module
    docstring.

    Built from the model (``NumpyEnsemble(model)``; the arrays are copies: ``NeuralPredictor`` rebuilds it when
    ``ModelFingerprint`` says the model changed). The members must share their architecture, width, depth,
    ``cv_residual``, neighbours and lengths (``supports`` says whether they do); their scales may differ.
    ``fused``: predictions run in the compiled pass (a GRU ensemble; set it to False for the NumPy pass)."""

    def __init__(self, model: AnyModel) -> None:
        import torch

        from riskmpc.prediction.neural.models import trajectory_members

        if not self.supports(model):
            raise ValueError(
                "ensemble members must all be TrajectoryModels of the same arch, hidden, layers, cv_residual, "
                "neighbours and lengths for NumPy inference"
            )
        members = trajectory_members(model)
        first = members[0]
        self.arch, self.obs_length, self.pred_length = first.arch, first.obs_length, first.pred_length
        self.neighbours, self.cv_residual, self.members = first.neighbours, first.cv_residual, len(members)
        self.hidden, self.layers = first.hidden, first.layers
        scale = np.array([float(m.displacement_scale.item()) for m in members])
        self.scale = scale.astype(F32)  # (M,), m
        inv = 1.0 / scale
        h = self.hidden
        self._rnn: list[_Recurrent] = []
        self._mlp: list[tuple[np.ndarray, np.ndarray]] = []
        if first.arch in ("gru", "lstm"):
            gates = 3 if first.arch == "gru" else 4
            # rows of the logistic gates, halved: sigma(x) = (1 + tanh(x / 2)) / 2
            half = np.ones(gates * h)
            if first.arch == "gru":
                half[: 2 * h] = 0.5  # r, z (n is a tanh)
            else:
                half[: 2 * h] = 0.5  # i, f
                half[3 * h :] = 0.5  # o (g is a tanh)
            for layer in range(first.layers):
                w_ih, w_hh, b_i, b_h = [], [], [], []
                for k, m in enumerate(members):
                    rnn = m.encoder
                    assert isinstance(rnn, torch.nn.RNNBase)
                    wi = _arr(getattr(rnn, f"weight_ih_l{layer}")).astype(np.float64)  # (G h, in)
                    if layer == 0:
                        wi = wi * inv[k]  # the features enter in metres
                    wh = _arr(getattr(rnn, f"weight_hh_l{layer}")).astype(np.float64)
                    bi = _arr(getattr(rnn, f"bias_ih_l{layer}")).astype(np.float64)
                    bh = _arr(getattr(rnn, f"bias_hh_l{layer}")).astype(np.float64)
                    if first.arch == "gru":
                        # b_hn sits inside r * (W_hn h + b_hn); the other hidden biases join the input's
                        bi = bi + np.concatenate([bh[: 2 * h], np.zeros(h)])
                        bh = np.concatenate([np.zeros(2 * h), bh[2 * h :]])
                    else:
                        bi, bh = bi + bh, np.zeros_like(bh)
                    w_ih.append((wi * half[:, None]).T)
                    w_hh.append((wh * half[:, None]).T)
                    b_i.append((bi * half)[None, :])
                    b_h.append((bh * half)[None, :])
                wi_s, wh_s, bi_s, bh_s = (np.stack(a) for a in (w_ih, w_hh, b_i, b_h))
                # GRU: the gates r, z and the candidate n as separate products, so that every array of the
                # recurrence is contiguous (NumPy is ~2.5x slower on column slices of these small arrays)
                cut = [slice(0, 2 * h), slice(2 * h, 3 * h)] if first.arch == "gru" else [slice(None)]
                self._rnn.append(_Recurrent(
                    w_ih=[_f32(wi_s[..., c]) for c in cut],
                    b_i=[_f32(bi_s[..., c]) for c in cut],
                    w_hh=[_f32(wh_s[..., c]) for c in cut],
                    b_hn=_f32(bh_s[..., cut[-1]]),
                    hh_finite=bool(np.all(np.isfinite(wh_s))),
                ))
        else:
            steps = first.obs_length - 1
            seqs = [_layers(m.encoder) for m in members]
            for i, mod in enumerate(seqs[0]):
                if isinstance(mod, torch.nn.Linear):
                    width = steps * HISTORY_FEATURES
                    scale_in = [np.full(width, inv[k]) for k in range(len(members))] if i == 1 else None
                    self._mlp.append(_stack_linear([s[i] for s in seqs], scale_in))
        self._social: list[tuple[np.ndarray, np.ndarray]] = []
        if first.neighbours:
            socials = [_layers(m.social) for m in members]
            nb_scale = [np.array([1 / m.neighbour_scale] * 2 + [inv[k]] * 2 + [1.0]) for k, m in enumerate(members)]
            self._social = [_stack_linear([s[0] for s in socials], nb_scale), _stack_linear([s[2] for s in socials])]
        # both heads read the same code: their first layers side by side, their second ones block-diagonal
        p = self.pred_length
        w1m, b1m = _stack_linear([_layers(m.head)[0] for m in members])
        w1c, b1c = _stack_linear([_layers(m.cov_head)[0] for m in members])
        w2m, b2m = _stack_linear([_layers(m.head)[2] for m in members])
        w2c, b2c = _stack_linear([_layers(m.cov_head)[2] for m in members])
        self._head1 = (np.ascontiguousarray(np.concatenate([w1m, w1c], axis=2)),
                       np.ascontiguousarray(np.concatenate([b1m, b1c], axis=2)))
        w2 = np.zeros((len(members), 2 * h, 5 * p))
        w2[:, :h, : 2 * p] = w2m * scale[:, None, None]  # mean offsets in m
        w2[:, h:, 2 * p :] = w2c
        b2 = np.concatenate([b2m * scale[:, None, None], b2c], axis=2).astype(np.float64)
        b2[..., 2 * p :].reshape(len(members), 1, p, 3)[..., :2] += CHOL_SHIFT  # softplus(x + shift): diagonal
        self._head2 = (_f32(w2), _f32(b2))
        self._steps = np.arange(1, p + 1, dtype=F32)[:, None]  # (N_p, 1): k of the CV residual
        # the largest m n k per batch row of any product above: batches up to rows_single_thread rows stay
        # under OpenBLAS' threading threshold without a limit
        steps = self.obs_length - 1
        per_row = [2 * h * 5 * p, (2 * h if self.neighbours else h) * 2 * h]
        if first.arch == "mlp":
            per_row += [steps * HISTORY_FEATURES * h, h * h]
        else:
            g = 3 if first.arch == "gru" else 4
            per_row += [steps * HISTORY_FEATURES * g * h, h * g * h, steps * h * g * h if first.layers > 1 else 0]
        if self.neighbours:
            per_row += [self.neighbours * 5 * h, self.neighbours * h * h]
        self.rows_single_thread = max(1, (_GEMM_ONE_THREAD - 1) // max(per_row))
        self._pack()

    # ------------------------------------------------------------------ weights file
    def save(self, path: str | Path, metadata: dict[str, Any] | None = None) -> Path:
        """Write the copied weights (and a JSON-ready ``metadata``, e.g. the checkpoint's dt and calibration) as
        one ``.npz``: ``NumpyEnsemble.load`` reads it back without torch, the same numbers bit for bit."""
        arrays: dict[str, np.ndarray] = {"scale": self.scale, "head1_w": self._head1[0], "head1_b": self._head1[1],
                                         "head2_w": self._head2[0], "head2_b": self._head2[1], "steps": self._steps}
        for i, rec in enumerate(self._rnn):
            for name in ("w_ih", "b_i", "w_hh"):
                for j, a in enumerate(getattr(rec, name)):
                    arrays[f"rnn{i}_{name}{j}"] = a
            arrays[f"rnn{i}_b_hn"] = rec.b_hn
        for i, (w, b) in enumerate(self._mlp):
            arrays[f"mlp{i}_w"], arrays[f"mlp{i}_b"] = w, b
        for i, (w, b) in enumerate(self._social):
            arrays[f"social{i}_w"], arrays[f"social{i}_b"] = w, b
        header = {"format": WEIGHTS_FORMAT, **{k: getattr(self, k) for k in _SCALARS},
                  "rnn": [{"blocks": len(r.w_ih), "hh_finite": r.hh_finite} for r in self._rnn],
                  "mlp": len(self._mlp), "social": len(self._social), "metadata": metadata or {}}
        out = Path(path)
        with out.open("wb") as fh:
            np.savez(fh, header=np.array(json.dumps(header)), **arrays)  # type: ignore[arg-type]
        return out

    @classmethod
    def load(cls, path: str | Path) -> tuple[NumpyEnsemble, dict[str, Any]]:
        """The ensemble and the metadata of a weights file written by ``save``. A file that is not one
        (truncated, foreign, holding pickled objects, another format version) or whose arrays do not fit the
        architecture its header names raises a ValueError naming the file and the fault."""
        try:
            with np.load(Path(path), allow_pickle=False) as z:
                header = json.loads(str(z["header"]))
                arrays = {k: np.ascontiguousarray(z[k]) for k in z.files if k != "header"}
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            # np.load raises ValueError for pickled objects (allow_pickle=False) and for foreign bytes
            raise ValueError(f"{path}: not a riskmpc weights file ({type(exc).__name__}: {exc})") from None
        if not isinstance(header, dict):
            raise ValueError(f"{path}: not a riskmpc weights file (its header is a {type(header).__name__})")
        if header.get("format") != WEIGHTS_FORMAT:
            raise ValueError(f"{path}: weights format {header.get('format')!r}, this riskmpc reads {WEIGHTS_FORMAT}")
        _check_weights(Path(path), header, arrays)
        self = cls.__new__(cls)
        for k in _SCALARS:
            setattr(self, k, header[k])
        self.scale, self._steps = arrays["scale"], arrays["steps"]
        self._head1 = (arrays["head1_w"], arrays["head1_b"])
        self._head2 = (arrays["head2_w"], arrays["head2_b"])
        self._rnn = [_Recurrent(w_ih=[arrays[f"rnn{i}_w_ih{j}"] for j in range(r["blocks"])],
                                b_i=[arrays[f"rnn{i}_b_i{j}"] for j in range(r["blocks"])],
                                w_hh=[arrays[f"rnn{i}_w_hh{j}"] for j in range(r["blocks"])],
                                b_hn=arrays[f"rnn{i}_b_hn"], hh_finite=bool(r["hh_finite"]))
                     for i, r in enumerate(header["rnn"])]
        self._mlp = [(arrays[f"mlp{i}_w"], arrays[f"mlp{i}_b"]) for i in range(header["mlp"])]
        self._social = [(arrays[f"social{i}_w"], arrays[f"social{i}_b"]) for i in range(header["social"])]
        self._pack()
        return self, dict(header["metadata"])

    def _pack(self) -> None:
        """The weights of a GRU ensemble laid out for the compiled forward pass (``_Fused``; ``fused``: it is
        used, None for the other architectures, which run in NumPy)."""
        self._kernel: _Fused | None = None
        self.fused = self.arch == "gru"
        if not self.fused:
            return
        m, h, rnn = self.members, self.hidden, self._rnn

        def ro(a: np.ndarray, dtype: Any = F32) -> np.ndarray:
            return frozen(a, dtype)

        cols = lambda parts: np.concatenate(parts, axis=2)  # noqa: E731 - [r, z] and n side by side
        deep = [cols(r.w_ih) for r in rnn[1:]]
        pad = -(5 * self.pred_length) % 16  # the heads' outputs padded with zero columns to whole vectors
        if self._social:
            (w1, b1), (w2, b2) = self._social
            social = (w1, b1[:, 0], w2, b2[:, 0])
        else:
            social = (np.zeros((m, NEIGHBOUR_FEATURES, 0)), np.zeros((m, 0)), np.zeros((m, 0, 0)), np.zeros((m, 0)))
        self._kernel = _Fused(
            w_in0=ro(cols(rnn[0].w_ih)),
            w_in=ro(np.stack(deep) if deep else np.zeros((0, m, h, 3 * h))),
            b_in=ro(np.stack([cols(r.b_i)[:, 0] for r in rnn])),
            w_hh=ro(np.stack([cols(r.w_hh) for r in rnn])),
            b_hn=ro(np.stack([r.b_hn[:, 0] for r in rnn])),
            hh_finite=ro(np.array([r.hh_finite for r in rnn]), np.bool_),
            soc_w1=ro(social[0]), soc_b1=ro(social[1]), soc_w2=ro(social[2]), soc_b2=ro(social[3]),
            head_w1=ro(self._head1[0]), head_b1=ro(self._head1[1][:, 0]),
            head_w2=ro(np.pad(self._head2[0], [(0, 0), (0, 0), (0, pad)])),
            head_b2=ro(np.pad(self._head2[1][:, 0], [(0, 0), (0, pad)])),
            steps=ro(self._steps[:, 0]), scale=ro(self.scale),
        )

    @staticmethod
    def supports(model: AnyModel) -> bool:
        """Whether every member is a ``TrajectoryModel`` and they share what stacking needs (arch, hidden,
        layers, cv_residual, neighbours, obs_length, pred_length)."""
        from riskmpc.prediction.neural.models import TrajectoryModel, ensemble_members

        raw = ensemble_members(model)
        if not raw or not all(isinstance(m, TrajectoryModel) for m in raw):
            return False
        keys = {(m.arch, m.hidden, m.layers, m.cv_residual, m.neighbours, m.obs_length, m.pred_length)
                for m in raw if isinstance(m, TrajectoryModel)}
        return len(keys) == 1

    # ------------------------------------------------------------------ forward pass
    def _encode(self, feats: np.ndarray) -> np.ndarray:
        """(B, T, 4) features in m -> the history code (M, B, hidden)."""
        b, steps = feats.shape[:2]
        m_count, h = self.members, self.hidden
        if self.arch == "mlp":
            x: np.ndarray = feats.reshape(1, b, steps * HISTORY_FEATURES)
            for w, bias in self._mlp:
                x = np.maximum(x @ w + bias, 0.0)
            return x
        # time-major rows (t, b): every member reads the same features
        seq: np.ndarray = feats.transpose(1, 0, 2).reshape(1, steps * b, HISTORY_FEATURES)
        for layer, rec in enumerate(self._rnn):
            last = layer == len(self._rnn) - 1  # its outputs are only the final state
            # input parts of the gates, (T, M, B, .) contiguous per step
            gi = [np.ascontiguousarray((seq @ w + bias).reshape(m_count, steps, b, w.shape[2]).transpose(1, 0, 2, 3))
                  for w, bias in zip(rec.w_ih, rec.b_i, strict=True)]
            state = np.zeros((m_count, b, h), dtype=F32)
            cell = np.zeros((m_count, b, h), dtype=F32) if self.arch == "lstm" else state  # the GRU has none
            outs = np.empty((0 if last else steps, m_count, b, h), dtype=F32)
            if self.arch == "gru":
                (g_rz, g_n), (w_rz, w_n), b_hn, tanh = gi, rec.w_hh, rec.b_hn, np.tanh
            for t in range(steps):
                if self.arch == "gru" and t == 0 and rec.hh_finite:  # h_0 = 0: no hidden products
                    rz = tanh(g_rz[0])
                    rz *= 0.5
                    rz += 0.5
                    n = rz[..., :h] * b_hn
                    n += g_n[0]
                    tanh(n, out=n)
                    state = n - rz[..., h:] * n
                elif self.arch == "gru":
                    rz = state @ w_rz
                    rz += g_rz[t]
                    tanh(rz, out=rz)
                    rz *= 0.5
                    rz += 0.5  # [r, z]
                    n = state @ w_n
                    n += b_hn
                    n *= rz[..., :h]
                    n += g_n[t]
                    tanh(n, out=n)
                    state = state - n
                    state *= rz[..., h:]
                    state += n  # (1 - z) n + z h
                else:
                    a = state @ rec.w_hh[0]
                    a += gi[0][t]
                    np.tanh(a, out=a)
                    a[..., : 2 * h] += 1.0
                    a[..., : 2 * h] *= 0.5
                    a[..., 3 * h :] += 1.0
                    a[..., 3 * h :] *= 0.5
                    cell = a[..., h : 2 * h] * cell + a[..., :h] * a[..., 2 * h : 3 * h]
                    state = a[..., 3 * h :] * np.tanh(cell)
                if not last:
                    outs[t] = state
            if not last:
                seq = outs.transpose(1, 0, 2, 3).reshape(m_count, steps * b, h)
        return state

    def _pool(self, positions: np.ndarray, neighbours: np.ndarray | None, mask: np.ndarray | None) -> np.ndarray:
        """Social pooling (``models._pool_neighbours``): (M, B, hidden), zeros without neighbours."""
        b, h = positions.shape[0], self.hidden
        if neighbours is None or neighbours.shape[1] == 0:
            return np.zeros((self.members, b, h), dtype=F32)
        if neighbours.ndim != 4 or neighbours.shape[0] != b or neighbours.shape[2:] != (2, 2):
            raise ValueError(f"neighbours must have shape ({b}, K, 2, 2), got {tuple(neighbours.shape)}")
        k = neighbours.shape[1]
        cur = neighbours[:, :, 1]
        rel = cur - positions[:, -1][:, None]
        rel_disp = (cur - neighbours[:, :, 0]) - (positions[:, -1] - positions[:, -2])[:, None]
        x = np.empty((b, k, 5), dtype=F32)
        x[..., :2] = rel
        x[..., 2:4] = rel_disp
        x[..., 4] = 1.0 / (1.0 + np.sqrt(rel[..., 0] ** 2 + rel[..., 1] ** 2))
        (w1, b1), (w2, b2) = self._social
        e = x.reshape(1, b * k, 5) @ w1
        e += b1
        np.maximum(e, 0.0, out=e)
        e = e @ w2
        e += b2
        np.maximum(e, 0.0, out=e)
        e = e.reshape(self.members, b, k, h)
        if mask is not None:
            if mask.shape != (b, k):
                raise ValueError(f"mask must have shape ({b}, {k}), got {tuple(mask.shape)}")
            if not mask.all():  # embeddings are >= 0 (ReLU): 0 is neutral for the max
                np.copyto(e, 0.0, where=~mask[None, :, :, None])
        return np.maximum.reduce(e, axis=2)

    def predict(
        self, positions: np.ndarray, neighbours: np.ndarray | None = None, mask: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """As ``EnsembleModel.predict`` (``TrajectoryModel.predict`` for one member), on arrays: positions
        (B, h, 2) in m, neighbours (B, K, 2, 2) in m with a (B, K) boolean mask -> mixture mean (B, N_p, 2)
        in m and covariance (B, N_p, 2, 2) in m^2, float32. Non-finite inputs or weights give non-finite rows,
        silently, as in torch (``NeuralPredictor`` predicts those rows by its fallback); in the compiled pass a
        row's numbers do not depend on the other rows."""
        kernel = self._kernel if self.fused else None
        if kernel is not None:
            pos = self._positions(positions)
            nb = None if neighbours is None else np.asarray(neighbours, dtype=F32)
            return self._predict_fused(kernel, pos, nb, mask, False)
        with np.errstate(invalid="ignore", over="ignore"):
            if np.ndim(positions) and np.shape(positions)[0] > self.rows_single_thread:
                with _blas_one_thread():
                    return self._predict(positions, neighbours, mask)
            return self._predict(positions, neighbours, mask)

    def predict_centred(
        self, history: np.ndarray, neighbours: np.ndarray | None = None, mask: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``predict`` of histories (B, h, 2) and neighbours (B, K, 2, 2) in any frame, each row centred on its
        history's last position in float64 before it is rounded to float32 (what ``NeuralPredictor`` feeds
        the network; the compiled pass centres them itself, without the intermediate arrays)."""
        kernel = self._kernel if self.fused else None
        hist = np.asarray(history, dtype=np.float64)
        if kernel is not None:
            self._check_positions(hist)
            return self._predict_fused(kernel, hist, neighbours, mask, True)
        origin = hist[:, -1:, :]
        nb = None if neighbours is None else np.asarray(neighbours, dtype=np.float64) - origin[:, :, None, :]
        return self.predict(hist - origin, nb, mask)

    def _positions(self, positions: np.ndarray) -> np.ndarray:
        pos = np.asarray(positions, dtype=F32)
        self._check_positions(pos)
        return pos

    def _check_positions(self, pos: np.ndarray) -> None:
        if pos.ndim != 3 or pos.shape[1] != self.obs_length or pos.shape[2] != 2:
            raise ValueError(f"positions must have shape (B, {self.obs_length}, 2), got {tuple(pos.shape)}")

    def _predict_fused(self, kernel: _Fused, pos: np.ndarray, neighbours: np.ndarray | None,
                       mask: np.ndarray | None, centre: bool) -> tuple[np.ndarray, np.ndarray]:
        """``predict`` (``predict_centred`` with ``centre``) of a GRU ensemble by the compiled ``_gru_forward``
        (one call, no BLAS): positions (B, h, 2) checked, neighbours as given."""
        b, p = pos.shape[0], self.pred_length
        nb, mk = _NO_NEIGHBOURS, _NO_MASK
        if self.neighbours and neighbours is not None and np.shape(neighbours)[1] != 0:
            nb = np.asarray(neighbours)
            if nb.ndim != 4 or nb.shape[0] != b or nb.shape[2:] != (2, 2):
                raise ValueError(f"neighbours must have shape ({b}, K, 2, 2), got {tuple(nb.shape)}")
            k = nb.shape[1]
            if mask is None:
                mk = np.ones((b, k), dtype=np.bool_)
            else:
                mk = np.asarray(mask, dtype=np.bool_)
                if mk.shape != (b, k):
                    raise ValueError(f"mask must have shape ({b}, {k}), got {tuple(mk.shape)}")
        mix = np.empty((b, p, 2), dtype=F32)
        cov = np.empty((b, p, 2, 2), dtype=F32)
        _gru_forward(frozen(pos), frozen(nb), frozen(mk, np.bool_), centre, *kernel, self.cv_residual,
                     _EPS32, mix, cov)
        return mix, cov

    def _predict(
        self, positions: np.ndarray, neighbours: np.ndarray | None, mask: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        pos = self._positions(positions)
        nb = None if neighbours is None else np.asarray(neighbours, dtype=F32)
        mk = None if mask is None else np.asarray(mask, dtype=bool)
        b, m_count, p = pos.shape[0], self.members, self.pred_length
        feats = np.concatenate([pos[:, 1:] - pos[:, :-1], pos[:, 1:] - pos[:, -1:]], axis=-1)  # in m
        code = self._encode(feats)
        if self.neighbours:
            code = np.concatenate([code, self._pool(pos, nb, mk)], axis=-1)
        w1, b1 = self._head1
        w2, b2 = self._head2
        hid = code @ w1
        hid += b1
        np.maximum(hid, 0.0, out=hid)
        out = hid @ w2
        out += b2  # (M, B, 5 N_p): mean offsets in m, then the Cholesky entries (diagonal ones shifted)
        base = pos[:, -1:, :]  # the last position, plus the CV residual's k d_{h-1}
        if self.cv_residual:
            base = base + self._steps * feats[:, -1:, :2]
        mix = np.empty((b, p, 2), dtype=F32)
        cov = np.empty((b, p, 2, 2), dtype=F32)
        _mixture(np.ascontiguousarray(out), frozen(base, F32), self.scale, F32(CHOL_EPS),
                 F32(1.0 / m_count), mix, cov)
        return mix, cov
