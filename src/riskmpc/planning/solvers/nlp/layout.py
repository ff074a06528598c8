"""The layout of the stage-wise NLP: how many obstacle and constraint slots it has (``Layout``, one NLP per layout)
and where each state, control and slack sits in its decision vector (``index``).

The NLP is ordered stage-wise, z = [x_0, u_0, x_1, u_1, ..., x_N], so that a structure-exploiting interior
point (fatrop) factorises it by a Riccati recursion over the stages. Two layouts of the same NLP: for fatrop
the safety slacks of step i are controls of stage i (those of step N reach x_N through the dynamics of stage
N - 1), 7 states and 4 controls per stage, about 20 % less time per fatrop solve than keeping the slacks as
states; IPOPT (and acados) keep them as states (``Layout.slack_states``: 9 states, 4 controls), the layout the
benchmarks of IPOPT were measured with (``benchmarks/README.md``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

__all__ = ["CONS", "FAR", "Index", "Layout", "index", "slot_capacity"]

FAR = 1.0e3  # m: where unused obstacle and static-point slots sit
CONS = 8  # parameters per safety-constraint slot: mx, my, cov_a, cov_b, cov_d, sqrt_lambda, d_safe, static flag


def slot_capacity(count: int) -> int:
    """The risk-slot capacity of an NLP that must hold ``count`` obstacles: the next of 1, 2, 4, 8, 12, 16, 24,
    32, 48, ... (2^k and 1.5 2^k). Masked slots cost as much as used ones in every Hessian, so the levels are
    finer than powers of two (10 obstacles: 12 slots, not 16), and few (each is an NLP to build and compile)."""
    if count <= 1:
        return 1
    p = 1 << (count - 1).bit_length()
    return p * 3 // 4 if p >= 16 and count <= p * 3 // 4 else p


@dataclass(frozen=True)
class Layout:
    """Sizes of one stage-wise NLP: horizon n, control horizon nc, risk slots jc, safety-constraint slots kc
    per step (shared by moving obstacles and static points), window nodes per axis, slacks per step: 2
    (moving obstacles, static points) or 0 (no safety constraints)."""

    n: int
    nc: int
    jc: int
    kc: int
    nodes: int
    ns: int
    slack_states: bool = False

    def nx(self, k: int) -> int:
        """States of stage k: [X, Y, psi, v, w, v_cmd_prev, w_cmd_prev] (+ the slacks of step N at k = N; with
        ``slack_states`` + the slacks of step k at every stage)."""
        return 7 + (self.ns if self.slack_states or k == self.n else 0)

    def nu(self, k: int) -> int:
        """Controls of stage k < N: [v_cmd, w_cmd] (+ the slacks of step k for k >= 1, + those of step N at
        k = N - 1, which reach x_N through the dynamics: stage N has no controls; with ``slack_states`` + the
        slacks of step k + 1, which the dynamics copy into x_{k+1})."""
        if self.slack_states:
            return 2 + self.ns
        return 2 + (self.ns if k >= 1 else 0) + (self.ns if k == self.n - 1 else 0)


@dataclass(frozen=True)
class Index:
    """Positions in the decision vector z = [x_0, u_0, ..., x_N] of one layout: states (N+1, 7), controls
    (N, 2), slacks of steps 1..N (N, ns), the same slacks where they are controls with their bound S >= 0
    (step N: the last controls of stage N - 1, equal to x_N's by the dynamics); nz entries in all."""

    x: np.ndarray
    u: np.ndarray
    s: np.ndarray
    bounded: np.ndarray
    nz: int


@functools.lru_cache(maxsize=64)
def index(lay: Layout) -> Index:
    n, ns = lay.n, lay.ns
    x = np.zeros((n + 1, 7), dtype=int)
    u = np.zeros((n, 2), dtype=int)
    sl = np.zeros((n, ns), dtype=int)
    if lay.slack_states:  # uniform stages [x_k (7 + ns), u_k (2 + ns)]: step k's slacks in x_k and u_{k-1}
        stride = 9 + 2 * ns
        x[:] = stride * np.arange(n + 1)[:, None] + np.arange(7)[None, :]
        u[:] = stride * np.arange(n)[:, None] + 7 + ns + np.arange(2)[None, :]
        sl[:] = stride * np.arange(1, n + 1)[:, None] + 7 + np.arange(ns)[None, :]
        bounded = u[:, :1] + 2 + np.arange(ns)[None, :]
        return _frozen(Index(x, u, sl, bounded, n * stride + 7 + ns))
    o = 0
    for k in range(n + 1):
        x[k] = o + np.arange(7)
        if k == n:
            if ns:
                sl[n - 1] = o + 7 + np.arange(ns)
            o += lay.nx(k)
            break
        o += lay.nx(k)
        u[k] = o + np.arange(2)
        if k >= 1 and ns:
            sl[k - 1] = o + 2 + np.arange(ns)
        o += lay.nu(k)
    bounded = sl.copy()
    if ns:
        bounded[n - 1] = u[n - 1, 0] + lay.nu(n - 1) - ns + np.arange(ns)
    return _frozen(Index(x, u, sl, bounded, o))


def _frozen(idx: Index) -> Index:
    """``idx`` with read-only arrays: ``index`` hands one cached object to every solver of the process (and
    every thread), so nobody may write into it."""
    for a in (idx.x, idx.u, idx.s, idx.bounded):
        a.flags.writeable = False
    return idx
