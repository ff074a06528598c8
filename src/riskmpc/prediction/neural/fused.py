"""The compiled arithmetic of the neural forward pass (``riskmpc.prediction.neural.inference``): the ensemble's
mixture moments (``_mixture``, shared by the NumPy and the compiled pass) and the compiled pass of a GRU ensemble
(``_gru_forward``) with its float32 building blocks (``_gemm``, ``_dense``, ``_tanh``, ``_softplus``, ``_relu``).
The layout of the weights these kernels read, and why they are written as they are, is in ``inference``'s
docstring; ``NumpyEnsemble`` is their only caller."""

from __future__ import annotations

import math

import numba
import numpy as np

__all__: list[str] = []


_EXP13 = tuple(1.0 / (i + 1) for i in range(13))  # the factors 1 / 1 .. 1 / 13 of e^w's Taylor polynomial


@numba.njit(inline="always", error_model="numpy")
def _softplus(x: np.float32) -> np.float32:  # pragma: no cover - compiled
    """softplus(x) = log(1 + e^x) of a float32, correctly rounded but for rare ties (float64 arithmetic without
    a libm call, so that a loop of it vectorises): max(x, 0) + log1p(u), u = e^{-|x|} = (e^w)^128 with
    w = -|x| / 128 and e^w by its Taylor polynomial of degree 13 (|x| clamped at 88, where u < 1e-38),
    log1p(u) = 2 atanh(z) with z = u / (2 + u) <= 1/3 by its series."""
    v = float(x)
    a = abs(v)
    if a > 88.0:
        a = 88.0
    w = a * (-1.0 / 128.0)
    u = 1.0 + w * _EXP13[12]  # e^w by its Taylor polynomial of degree 13 (Horner)
    for i in range(11, -1, -1):
        u = 1.0 + w * _EXP13[i] * u
    for _ in range(7):
        u = u * u
    z = u / (2.0 + u)
    q = z * z
    series = 1.0 + q * (1.0 / 3.0 + q * (1.0 / 5.0 + q * (1.0 / 7.0 + q * (1.0 / 9.0 + q * (1.0 / 11.0 + q * (
        1.0 / 13.0 + q * (1.0 / 15.0 + q * (1.0 / 17.0 + q * (1.0 / 19.0 + q / 21.0)))))))))
    return np.float32((v if v > 0.0 else 0.0) + 2.0 * z * series)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _mixture(out: np.ndarray, base: np.ndarray, scale: np.ndarray, eps: np.float32, inv_m: np.float32,
             mix: np.ndarray, cov: np.ndarray) -> None:  # pragma: no cover - compiled
    """The ensemble's Gaussian from the members' head outputs out (M, B, 5 N_p) (float32 throughout, the
    operations of the NumPy expressions it replaces): member m's mean at step i is out[m, b, 2i:2i+2] + base
    (base (B, 1 or N_p, 2)), its Cholesky factor L = s_m [[d0, 0], [off, d1]] with d = softplus(raw) + eps
    (``_softplus``) and off = raw * s_m from out[m, b, 2 N_p + 3i : 2 N_p + 3i + 3]; the mixture
    mean (1/M) sum_m mu_m into mix (B, N_p, 2) and the covariance (1/M) sum_m (L L^T + dev dev^T) into cov
    (B, N_p, 2, 2), summed over the members in order."""
    m_count, nb = out.shape[0], out.shape[1]
    p = mix.shape[1]
    last = base.shape[1] - 1
    zero = np.float32(0.0)
    mu = np.empty((m_count, 2), dtype=np.float32)
    dg = np.empty((m_count, 3), dtype=np.float32)
    sp = np.empty((m_count, nb, 3 * p), dtype=np.float32)  # softplus of every Cholesky entry, in one loop each
    for m in range(m_count):
        for b in range(nb):
            raw, soft = out[m, b, 2 * p : 5 * p], sp[m, b]
            for c in range(3 * p):
                soft[c] = _softplus(raw[c])
    for b in range(nb):
        for i in range(p):
            k = min(i, last)
            for m in range(m_count):
                mu[m, 0] = out[m, b, 2 * i] + base[b, k, 0]
                mu[m, 1] = out[m, b, 2 * i + 1] + base[b, k, 1]
                for c in range(2):
                    dg[m, c] = (sp[m, b, 3 * i + c] + eps) * scale[m]
                dg[m, 2] = out[m, b, 2 * p + 3 * i + 2] * scale[m]
            sx = mu[0, 0]
            sy = mu[0, 1]
            for m in range(1, m_count):
                sx += mu[m, 0]
                sy += mu[m, 1]
            mx, my = sx * inv_m, sy * inv_m
            mix[b, i, 0], mix[b, i, 1] = mx, my
            c00 = c01 = c11 = zero
            for m in range(m_count):
                dx, dy = mu[m, 0] - mx, mu[m, 1] - my
                d0, off, d1 = dg[m, 0], dg[m, 2], dg[m, 1]
                a = d0 * d0 + dx * dx
                e = d0 * off + dx * dy
                f = off * off + d1 * d1 + dy * dy
                if m == 0:
                    c00, c01, c11 = a, e, f
                else:
                    c00 += a
                    c01 += e
                    c11 += f
            cov[b, i, 0, 0] = c00 * inv_m
            cov[b, i, 0, 1] = cov[b, i, 1, 0] = c01 * inv_m
            cov[b, i, 1, 1] = c11 * inv_m


# tanh in float32 (``_tanh``): an odd polynomial below |x| = 0.5625 (a near-minimax fit, relative error 1.3e-9),
# 1 - 2 / (e^{2|x|} + 1) above, with e^y = 2^n e^r (n = round(y / ln 2), r = y - n ln 2 in two parts, e^r by its
# Taylor polynomial of degree 7)
_T1, _T2, _T3, _T4, _T5 = (np.float32(c) for c in (-0.33333313, 0.13332452, -0.053837426, 0.021007448,
                                                    -0.0061797956))
_LOG2E, _LN2_HI, _LN2_LO = np.float32(1.4426950408889634), np.float32(0.693359375), np.float32(-2.12194440e-4)
_E2, _E3, _E4, _E5, _E6, _E7 = (np.float32(1.0 / math.factorial(i)) for i in range(2, 8))


@numba.njit(inline="always", error_model="numpy")
def _tanh(x: np.float32) -> np.float32:  # pragma: no cover - compiled
    """tanh of a float32 within 1.5 ulp (NumPy's own: 1.4), in float32 arithmetic without a libm call, so that
    a loop of it vectorises; |x| is clamped at 9.5 (tanh rounds to 1 there), NaN stays NaN."""
    one = np.float32(1.0)
    a = abs(x)
    if a > np.float32(9.5):
        a = np.float32(9.5)
    s = x * x
    small = x + x * s * (_T1 + s * (_T2 + s * (_T3 + s * (_T4 + s * _T5))))
    y = a + a
    t = y * _LOG2E + np.float32(0.5)
    if not t < np.float32(28.0):  # NaN too: the integer conversion below must not see it
        t = np.float32(28.0)
    n = np.int32(t)
    fn = np.float32(n)
    r = (y - fn * _LN2_HI) - fn * _LN2_LO
    e = (one + r * (one + r * (_E2 + r * (_E3 + r * (_E4 + r * (_E5 + r * (_E6 + r * _E7))))))) \
        * np.float32(np.int32(1) << n)
    large = one - np.float32(2.0) / (e + one)
    if x < np.float32(0.0):
        large = -large
    return small if a < np.float32(0.5625) else large


@numba.njit(inline="always", error_model="numpy")
def _relu(x: np.float32) -> np.float32:  # pragma: no cover - compiled
    """max(x, 0) as np.maximum(x, 0): NaN stays NaN."""
    return np.float32(0.0) if x < np.float32(0.0) else x


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _gemm(x: np.ndarray, w: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """out (B, n) = x (B, k) @ w (k, n) in float32, each sum taken over k in order (as a plain loop would),
    two rows and four k at a time so that a row of w read once serves eight products."""
    rows, k_in, n = x.shape[0], w.shape[0], w.shape[1]
    zero = np.float32(0.0)
    b = 0
    while b + 2 <= rows:
        o0, o1 = out[b], out[b + 1]
        for j in range(n):
            o0[j] = zero
            o1[j] = zero
        k = 0
        while k + 4 <= k_in:
            w0, w1, w2, w3 = w[k], w[k + 1], w[k + 2], w[k + 3]
            s0, s1, s2, s3 = x[b, k], x[b, k + 1], x[b, k + 2], x[b, k + 3]
            t0, t1, t2, t3 = x[b + 1, k], x[b + 1, k + 1], x[b + 1, k + 2], x[b + 1, k + 3]
            for j in range(n):
                v0, v1, v2, v3 = w0[j], w1[j], w2[j], w3[j]
                o0[j] = (((o0[j] + s0 * v0) + s1 * v1) + s2 * v2) + s3 * v3
                o1[j] = (((o1[j] + t0 * v0) + t1 * v1) + t2 * v2) + t3 * v3
            k += 4
        while k < k_in:
            wk = w[k]
            s0, t0 = x[b, k], x[b + 1, k]
            for j in range(n):
                o0[j] += s0 * wk[j]
                o1[j] += t0 * wk[j]
            k += 1
        b += 2
    if b < rows:  # the last row of an odd count
        o0 = out[b]
        for j in range(n):
            o0[j] = zero
        k = 0
        while k + 4 <= k_in:
            w0, w1, w2, w3 = w[k], w[k + 1], w[k + 2], w[k + 3]
            s0, s1, s2, s3 = x[b, k], x[b, k + 1], x[b, k + 2], x[b, k + 3]
            for j in range(n):
                o0[j] = (((o0[j] + s0 * w0[j]) + s1 * w1[j]) + s2 * w2[j]) + s3 * w3[j]
            k += 4
        while k < k_in:
            wk = w[k]
            s0 = x[b, k]
            for j in range(n):
                o0[j] += s0 * wk[j]
            k += 1


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _dense(x: np.ndarray, w: np.ndarray, bias: np.ndarray, out: np.ndarray, relu: bool) -> None:  # pragma: no cover
    """out (B, n) = x (B, k) @ w (k, n) + bias (n,) (``_gemm``, then the bias), through a ReLU if ``relu``."""
    _gemm(x, w, out)
    for b in range(out.shape[0]):
        o = out[b]
        for j in range(o.shape[0]):
            v = o[j] + bias[j]
            o[j] = _relu(v) if relu else v


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _gru_forward(pos_in: np.ndarray, nb_in: np.ndarray, mask: np.ndarray, centre: bool, w_in0: np.ndarray,
                 w_in: np.ndarray, b_in: np.ndarray, w_hh: np.ndarray, b_hn: np.ndarray, hh_finite: np.ndarray,
                 soc_w1: np.ndarray, soc_b1: np.ndarray, soc_w2: np.ndarray, soc_b2: np.ndarray,
                 head_w1: np.ndarray, head_b1: np.ndarray, head_w2: np.ndarray, head_b2: np.ndarray,
                 steps: np.ndarray, scale: np.ndarray, cv_residual: bool, eps: np.float32, mix: np.ndarray,
                 cov: np.ndarray) -> None:  # pragma: no cover - compiled
    """``NumpyEnsemble._predict`` of a GRU ensemble in one call (the weights: ``_Fused``'s fields in order):
    positions (B, h, 2) in m and neighbours (B, K, 2, 2) with their mask (B, K) (K = 0: no social pooling,
    zeros), float64, rounded to float32 (after subtracting each row's last position with ``centre``) -> the
    mixture mean mix (B, N_p, 2) and covariance cov (B, N_p, 2, 2), float32 throughout (see the module
    docstring)."""
    f32 = np.float32
    rows, t_len = pos_in.shape[0], pos_in.shape[1]
    k_nb = nb_in.shape[1]
    pos = np.empty((rows, t_len, 2), dtype=f32)
    nb = np.empty((rows, k_nb, 2, 2), dtype=f32)
    for b in range(rows):
        ox = pos_in[b, t_len - 1, 0] if centre else 0.0
        oy = pos_in[b, t_len - 1, 1] if centre else 0.0
        for t in range(t_len):  # x - 0.0 is x exactly (-0.0, infinities and NaN included)
            pos[b, t, 0] = pos_in[b, t, 0] - ox
            pos[b, t, 1] = pos_in[b, t, 1] - oy
        for k in range(k_nb):
            for u in range(2):
                nb[b, k, u, 0] = nb_in[b, k, u, 0] - ox
                nb[b, k, u, 1] = nb_in[b, k, u, 1] - oy
    n_steps = t_len - 1
    layers, m_count, h = w_hh.shape[0], w_hh.shape[1], w_hh.shape[2]
    g3 = 3 * h
    social = soc_w1.shape[2] > 0
    p = mix.shape[1]
    zero, half = f32(0.0), f32(0.5)
    # features (eq. (10)): backward differences and offsets from the last position, time-major
    feats = np.empty((n_steps, rows, 4), dtype=f32)
    for b in range(rows):
        lx, ly = pos[b, t_len - 1, 0], pos[b, t_len - 1, 1]
        for t in range(n_steps):
            feats[t, b, 0] = pos[b, t + 1, 0] - pos[b, t, 0]
            feats[t, b, 1] = pos[b, t + 1, 1] - pos[b, t, 1]
            feats[t, b, 2] = pos[b, t + 1, 0] - lx
            feats[t, b, 3] = pos[b, t + 1, 1] - ly
    nb_x = np.empty((rows, k_nb, 5), dtype=f32)  # the neighbours' inputs, shared by the members
    if social:
        for b in range(rows):
            lx, ly = pos[b, t_len - 1, 0], pos[b, t_len - 1, 1]
            dx = lx - pos[b, t_len - 2, 0]
            dy = ly - pos[b, t_len - 2, 1]
            for k in range(k_nb):
                rx = nb[b, k, 1, 0] - lx
                ry = nb[b, k, 1, 1] - ly
                nb_x[b, k, 0] = rx
                nb_x[b, k, 1] = ry
                nb_x[b, k, 2] = (nb[b, k, 1, 0] - nb[b, k, 0, 0]) - dx
                nb_x[b, k, 3] = (nb[b, k, 1, 1] - nb[b, k, 0, 1]) - dy
                nb_x[b, k, 4] = f32(1.0) / (f32(1.0) + np.sqrt(rx * rx + ry * ry))
    state = np.empty((rows, h), dtype=f32)
    gin = np.empty((rows, g3), dtype=f32)
    acc = np.empty((rows, g3), dtype=f32)
    seq = np.empty((n_steps if layers > 1 else 0, rows, h), dtype=f32)
    width = head_w1.shape[1]
    code = np.zeros((rows, width), dtype=f32)
    hid = np.empty((rows, head_w1.shape[2]), dtype=f32)
    out = np.empty((m_count, rows, head_w2.shape[2]), dtype=f32)
    e1 = np.empty((rows * k_nb, h), dtype=f32)
    e2 = np.empty((rows * k_nb, h), dtype=f32)
    for m in range(m_count):
        for layer in range(layers):
            last = layer == layers - 1
            wh = w_hh[layer, m]
            bn = b_hn[layer, m]
            state[:] = zero
            for t in range(n_steps):
                if layer == 0:
                    _dense(feats[t], w_in0[m], b_in[layer, m], gin, False)
                else:
                    _dense(seq[t], w_in[layer - 1, m], b_in[layer, m], gin, False)
                if t == 0 and hh_finite[layer]:  # h_0 = 0: no hidden products
                    for b in range(rows):
                        for j in range(2 * h):
                            acc[b, j] = half + half * _tanh(gin[b, j])  # [r, z]
                        for j in range(h):
                            n = _tanh(acc[b, j] * bn[j] + gin[b, 2 * h + j])
                            state[b, j] = n - acc[b, h + j] * n
                else:
                    _gemm(state, wh, acc)
                    for b in range(rows):
                        for j in range(2 * h):
                            acc[b, j] = half + half * _tanh(acc[b, j] + gin[b, j])  # [r, z]
                        for j in range(h):
                            n = _tanh((acc[b, 2 * h + j] + bn[j]) * acc[b, j] + gin[b, 2 * h + j])
                            state[b, j] = (state[b, j] - n) * acc[b, h + j] + n  # (1 - z) n + z h
                if not last:
                    seq[t] = state
        code[:, :h] = state
        if social:  # social pooling: the max over the unmasked neighbours' embeddings (>= 0: 0 without any)
            _dense(nb_x.reshape(rows * k_nb, 5), soc_w1[m], soc_b1[m], e1, True)
            _dense(e1, soc_w2[m], soc_b2[m], e2, True)
            for b in range(rows):
                for j in range(h):
                    code[b, h + j] = zero
                pooled = code[b, h:]
                for k in range(k_nb):
                    if mask[b, k]:
                        e = e2[b * k_nb + k]
                        for j in range(h):
                            v, c = e[j], pooled[j]
                            pooled[j] = v if v > c or v != v else c  # NaN propagates, as np.maximum
        _dense(code, head_w1[m], head_b1[m], hid, True)
        _dense(hid, head_w2[m], head_b2[m], out[m], False)
    base = np.empty((rows, p if cv_residual else 1, 2), dtype=f32)
    for b in range(rows):
        lx, ly = pos[b, t_len - 1, 0], pos[b, t_len - 1, 1]
        for i in range(base.shape[1]):
            if cv_residual:  # the last position plus k d_{h-1}
                base[b, i, 0] = lx + steps[i] * feats[n_steps - 1, b, 0]
                base[b, i, 1] = ly + steps[i] * feats[n_steps - 1, b, 1]
            else:
                base[b, i, 0], base[b, i, 1] = lx, ly
    _mixture(out, base, scale, eps, f32(1.0 / m_count), mix, cov)
