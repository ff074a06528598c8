"""The crowd solver (``solver.type = "lattice"``, the default): a sampling MPC that scores a lattice of
manoeuvres and MPPI refinements of the best of them on the paper's exact cost (26)-(27) and safety penalty
(29)/(30), with three changes that make it safe and decisive among walking people.

The candidates, every solve, all rolled out through the model (4) under the limits (28)
(``rollout_projected_batch``):

* the warm start (the previous plan shifted) and braking;
* constant arcs: every (v_cmd, w_cmd) of ``speeds`` x ``turn_rates`` (fractions of v_max, w_max; with
  ``v_min < 0`` also reversing arcs), which is where escapes sideways and backwards come from;
* turn, then straight on: a turn at +-w_max or +-w_max / 2 held for ``turn_times`` s, then w_cmd = 0, at full
  and half speed (a dash behind a person or through a gap);
* going to the goal and stopping there: a heading-tracking law toward the goal whose speed ramps down to
  reach it at rest (``goal_gains``; the candidates that let a robot finish among standing people);
* MPPI (Williams et al.): ``iterations`` rounds of ``samples`` perturbations of the best candidate so far,
  drawn at ``knots`` points of the horizon and interpolated linearly in between (smooth plans), weighted by
  exp(-(J - J_min) / lambda) with lambda = ``temperature`` times the spread of the best tenth of the costs.

The lowest cost among all of them is the plan. The changes to the cost, all in the problem the solver
scores (the plan's report still evaluates the paper's cost on the planner's prediction):

1. **Who may stop.** A person who walks may also stop: each moving obstacle counts a second time as stopping
   smoothly, mean p_0 + v_0 tau (1 - exp(-t / tau)) with ``stop_time`` tau, its covariance as predicted
   (people slow down at their goals and in front of the robot; a plan that only fits the constant-velocity
   future runs into them).
2. **Bounded inflation.** The prediction's covariance grows without bound over a long look-ahead, and the
   chance constraint (30) or the inflated distance (25) then forbids every plan: the freezing robot. Each
   covariance is scaled down where needed so that its margin kappa sqrt(lambda_max) (and k sqrt(lambda_max)
   of (25)) is at most ``inflation_cap`` m for a person walking at 0.5 m/s or faster, and ``standing_cap`` m
   for one standing, linearly in between (a standing person's covariance grows with the look-ahead like a
   walker's, and would bar a goal next to them).
3. **Time-weighted safety.** The safety penalty counts at full weight up to ``hard_time`` s ahead and decays
   by ``discount`` per step after it, so that what will happen soon dominates the choice while a collision
   predicted 3 s ahead still rules out a plan that cannot escape it later (a unicycle needs 1.5-2 s to get out
   of a person's way). With ``speed_slack`` > 0 (2 by default) the moving-obstacle slack of a step also
   weighs 1 + speed_slack |v| / v_max, so that among plans that cannot keep a person's constraint the slower
   ones win.
4. **Contact first.** A candidate whose rollout overlaps a predicted person's disc (robot radius plus theirs,
   no margin, on either hypothesis of 1.) or a static point's within ``contact_time`` s (1 s by default) loses
   to every candidate that touches later or not at all; the cost decides among candidates that touch at the
   same step. Among plans that all break a safety margin, the one that postpones the contact the longest wins,
   so that a crowd closing in does not make the cheapest violation the one that walks into a person.
5. **Room at a goal beside someone standing.** The collision risk (23) of a person standing (predicted slower
   than 0.1 m/s) by the goal (their disc within 1 m of it) counts from ``standing_risk_shift`` m closer (0.15 by
   default): a goal a person stands next to is otherwise ringed by risk the goal's pull cannot outweigh, and the
   robot parks just outside the goal's tolerance. Their safety constraint, and so the slack penalty, is
   unchanged; people standing elsewhere keep the paper's risk (they may walk on).

The solve's time is bounded: the lattice is always scored; an MPPI round starts only if it is expected to end
before the deadline (the planning step's, else ``max_solve_ms`` after the start of the solve), by the duration
of the latest round measured. Braking is always a candidate, so a finite plan always exists.
People whose predicted path no rollout of the horizon can come near (``within_reach``: their slack, truncated
risk and contact are exactly zero for every candidate) are left out of the scoring: the same numbers, a fraction
of the work in a large scene.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numba
import numpy as np

from riskmpc.config import LatticeOptions, PlannerConfig, solver_options
from riskmpc.kernels import frozen
from riskmpc.model.dynamics import rollout_projected
from riskmpc.model.limits import brake_speed, reach_bound
from riskmpc.planning.costs import evaluate_costs
from riskmpc.planning.costs.map import MapRiskTable
from riskmpc.planning.problem import ProblemData
from riskmpc.planning.risk import chance_quantile, first_contacts, safe_distance, safety_violation
from riskmpc.planning.solvers.base import Guess, NothingToCompile, SolveOutput, rollout_output
from riskmpc.types import FloatArray

__all__ = ["LatticeSolver", "hypotheses", "manoeuvres", "safety_profile", "standing_risk", "within_reach"]

_MOVING = 0.1  # m/s: a person slower than this is standing, no stopping hypothesis of its own
_WALKING = 0.5  # m/s: from this speed on a person's margin may reach inflation_cap
_BY_GOAL = 1.0  # m: a standing person whose disc comes this close to the goal has standing_risk_shift
_CONTACT_RANK = 1e9  # rank cost per step of the contact look-ahead lost to a predicted contact (above any cost)
_REACH_GUARD = 1e-4  # m: within_reach keeps this much beyond its bound (the kernels round, and add 1e-12 under roots)


def _motion(mean: FloatArray, dt: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Each obstacle's position now, velocity and speed, (J, 2), (J, 2), (J,), from its predicted means
    (J, N, 2) (the first step's displacement; standing when N < 2)."""
    v0 = (mean[:, 1] - mean[:, 0]) / dt if mean.shape[1] >= 2 else np.zeros((mean.shape[0], 2))
    return mean[:, 0] - v0 * dt, v0, np.hypot(v0[:, 0], v0[:, 1])


def hypotheses(data: ProblemData, cfg: PlannerConfig, options: LatticeOptions) -> ProblemData:
    """The problem the crowd solver scores: the covariances bounded (margin <= ``inflation_cap``) and, with
    ``stop_time`` > 0, each moving obstacle once more as stopping (see the module)."""
    if data.num_obstacles == 0:
        return data
    mean, cov, radius = np.asarray(data.obs_mean), np.asarray(data.obs_cov), np.asarray(data.obs_radius)
    r = cfg.risk
    k = max(float(chance_quantile(r.chance_epsilon)) if r.constraint == "chance" else 0.0, float(r.k_sigma))
    dt = cfg.dt
    p0, v0, speed = _motion(mean, dt)
    if k > 0:
        # the cap of a standing person's margin is standing_cap, of one walking at _WALKING or faster inflation_cap
        cap = options.standing_cap + (options.inflation_cap - options.standing_cap) * np.minimum(1.0, speed / _WALKING)
        scale = np.minimum(1.0, (cap[:, None] / np.maximum(k * data.sqrt_lambda, 1e-12)) ** 2)  # (J, N)
        cov = cov * scale[..., None, None]
    if options.stop_time > 0 and mean.shape[1] >= 2:
        moving = speed > _MOVING
        if moving.any():
            t = dt * np.arange(1, mean.shape[1] + 1)
            reach = options.stop_time * (1.0 - np.exp(-t / options.stop_time))  # (N,)
            stop_mean = p0[moving, None, :] + v0[moving, None, :] * reach[None, :, None]
            mean = np.concatenate([mean, stop_mean])
            cov = np.concatenate([cov, cov[moving]])
            radius = np.concatenate([radius, radius[moving]])
    return dataclasses.replace(data, obs_mean=np.ascontiguousarray(mean), obs_cov=np.ascontiguousarray(cov),
                               obs_radius=np.ascontiguousarray(radius))


def standing_risk(scored: ProblemData, cfg: PlannerConfig, options: LatticeOptions) -> ProblemData | None:
    """The problem of the cost terms: ``scored`` with the radius of every obstacle standing (predicted slower
    than 0.1 m/s) by the goal (its disc within 1 m of it) reduced by ``standing_risk_shift``, so that its
    collision risk (23) starts that much closer (the safety slacks and the contact test keep the true radii);
    None when nothing changes."""
    mean = np.asarray(scored.obs_mean)
    if options.standing_risk_shift <= 0 or scored.num_obstacles == 0 or mean.shape[1] < 2:
        return None
    p0, _, speed = _motion(mean, cfg.dt)
    to_goal = np.hypot(p0[:, 0] - scored.goal[0], p0[:, 1] - scored.goal[1])
    standing = (speed <= _MOVING) & (to_goal <= _BY_GOAL + np.asarray(scored.obs_radius))
    if not standing.any():
        return None
    radius = np.asarray(scored.obs_radius, dtype=float) - np.where(standing, options.standing_risk_shift, 0.0)
    return dataclasses.replace(scored, obs_radius=np.ascontiguousarray(radius))


def within_reach(scored: ProblemData, costed: ProblemData, cfg: PlannerConfig, map_reads_obstacles: bool
                 ) -> np.ndarray | None:
    """The moving obstacles of ``scored`` (and the same rows of ``costed``: ``scored`` with other radii, as
    ``standing_risk`` makes it) that any rollout from x0 can reach within the horizon, or None when they all count
    (keep everything).

    A rollout is at most i dt v_bound from p_0 after i steps (``reach_bound``). An obstacle whose predicted mean
    at every step stays farther than that plus its safety distance and chance margin (30) (or the inflated
    distance (25)), plus the influence distance z_c of the truncated risk (23) (on ``costed``'s radius), adds
    exactly zero to every rollout's slack, risk and contact test: leaving it out changes no number the solver
    ranks by, and saves its share of the work (most of a large scene's people are out of reach). With the
    paper's unbounded risk (``influence_distance`` None), or a map term that sums the obstacles itself
    (``map_reads_obstacles``), every obstacle counts."""
    r = cfg.risk
    if scored.num_obstacles == 0 or r.influence_distance is None or map_reads_obstacles:
        return None
    n = scored.obs_mean.shape[1]
    reach = reach_bound(scored.x0, cfg) * cfg.dt * np.arange(1, n + 1)  # (N,): the rollout's step i = 1..N
    gap = np.hypot(scored.obs_mean[..., 0] - scored.x0[0], scored.obs_mean[..., 1] - scored.x0[1]) - reach
    spread = scored.sqrt_lambda * max(float(chance_quantile(r.chance_epsilon)), float(r.k_sigma))
    safe = safe_distance(cfg.robot_radius, np.asarray(scored.obs_radius, dtype=float), r.d_margin)[:, None]
    costed_safe = safe_distance(cfg.robot_radius, np.asarray(costed.obs_radius, dtype=float), r.d_margin)[:, None]
    # costed differs from scored only in radii: its covariances, and so sqrt_lambda, are scored's
    need = np.maximum(safe + spread, costed_safe + r.k_sigma * scored.sqrt_lambda + r.influence_distance)
    need = np.maximum(need, cfg.robot_radius + np.asarray(scored.obs_radius, dtype=float)[:, None])  # contact
    keep = ~np.all(gap > need + _REACH_GUARD, axis=1)  # NaN compares False: kept
    return None if keep.all() else np.flatnonzero(keep)


def _rows(data: ProblemData, keep: np.ndarray) -> ProblemData:
    """``data`` with the moving obstacles ``keep`` only."""
    return dataclasses.replace(data, obs_mean=np.ascontiguousarray(data.obs_mean[keep]),
                               obs_cov=np.ascontiguousarray(data.obs_cov[keep]),
                               obs_radius=np.ascontiguousarray(np.asarray(data.obs_radius, dtype=float)[keep]))


def safety_profile(cfg: PlannerConfig, options: LatticeOptions) -> FloatArray:
    """The weight of the safety penalty at steps 1..N_p: 1 up to ``hard_time``, then ``discount`` per step."""
    t = cfg.dt * np.arange(1, cfg.prediction_horizon + 1)
    late = np.maximum(0.0, np.ceil((t - options.hard_time) / cfg.dt - 1e-9))
    return np.asarray(options.discount**late, dtype=float)


def manoeuvres(x0: FloatArray, goal: FloatArray, cfg: PlannerConfig, options: LatticeOptions) -> FloatArray:
    """The lattice of command sequences (B, N_p, 2) from state x0 (see the module), before the projection
    onto the limits."""
    n, dt = cfg.prediction_horizon, cfg.dt
    vmax, wmax = cfg.v_max, cfg.w_max
    seqs: list[FloatArray] = []
    speeds = sorted({float(np.clip(f * vmax, cfg.v_min, vmax)) for f in options.speeds}
                    | ({cfg.v_min} if cfg.v_min < 0 else set()))
    for v in speeds:
        for f in options.turn_rates:
            for sign in ((1.0,) if f == 0 else (1.0, -1.0)):
                u = np.empty((n, 2))
                u[:, 0], u[:, 1] = v, sign * f * wmax
                seqs.append(u)
    for t_turn in options.turn_times:
        steps = max(1, min(n, int(round(t_turn / dt))))
        for f in (1.0, 0.5):
            for sign in (1.0, -1.0):
                for v in (vmax, 0.5 * vmax):
                    u = np.zeros((n, 2))
                    u[:, 0] = v
                    u[:steps, 1] = sign * f * wmax
                    seqs.append(u)
    seqs.extend(_goal_seeking(x0, goal, cfg, options))
    return np.stack(seqs)


def _goal_seeking(x0: FloatArray, goal: FloatArray, cfg: PlannerConfig, options: LatticeOptions) -> list[FloatArray]:
    """Command sequences of a heading-tracking law toward ``goal`` that arrive at rest: w_cmd = gain * heading
    error, v_cmd = the speed from which the lag of (4) stops within the remaining distance, slowed while the
    heading error is large; one sequence per gain and top speed (``_track_goal``)."""
    gains = np.asarray(options.goal_gains, dtype=float)
    tops = np.array([cfg.v_max, 0.5 * cfg.v_max])
    out = np.empty((len(gains) * len(tops), cfg.prediction_horizon, 2))
    _track_goal(np.ascontiguousarray(x0, dtype=float), np.ascontiguousarray(goal[:2], dtype=float), gains, tops,
                cfg.dt, cfg.tau_v, cfg.tau_w, cfg.tau_w * cfg.angular_accel_max, cfg.v_min, cfg.v_max, cfg.w_max, out)
    return list(out)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _track_goal(x0: np.ndarray, goal: np.ndarray, gains: np.ndarray, tops: np.ndarray, dt: float, tau_v: float,
                tau_w: float, span: float, v_min: float, v_max: float, w_max: float,
                out: np.ndarray) -> None:  # pragma: no cover - compiled
    """The goal-seeking law of ``_goal_seeking`` from x0 for each (gain, top speed), into out (G * T, N, 2),
    simulated through the model (4) (the commands lie within the limits (28) already)."""
    n = out.shape[1]
    b = 0
    for gain in gains:
        for top in tops:
            X, Y, psi, v, w = x0[0], x0[1], x0[2], x0[3], x0[4]
            for i in range(n):
                dx, dy = goal[0] - X, goal[1] - Y
                dist = math.sqrt(dx * dx + dy * dy)
                bearing = math.atan2(dy, dx) - psi
                err = math.atan2(math.sin(bearing), math.cos(bearing))
                if dist < 1e-3:
                    err = 0.0
                c = max(0.0, math.cos(err))
                vc = min(top, dist / (tau_v + dt)) * (c * c)
                vc = min(max(vc, max(v_min, 0.0)), v_max)
                wc = min(max(gain * err, -w_max, w - span), w_max, w + span)
                out[b, i, 0] = vc
                out[b, i, 1] = wc
                X, Y, psi = X + dt * v * math.cos(psi), Y + dt * v * math.sin(psi), psi + dt * w
                v, w = v + dt * (vc - v) / tau_v, w + dt * (wc - w) / tau_w
            b += 1


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _rollouts(u: np.ndarray, x0: np.ndarray, states: np.ndarray, dt: float, tv: float, tw: float, span: float,
              v_lo: float, v_hi: float, w_max: float) -> None:  # pragma: no cover - compiled
    """``rollout_projected`` for each sequence of a batch u (B, N, 2), into states (B, N+1, 5)."""
    for b in range(u.shape[0]):
        rollout_projected(u[b], x0, states[b], dt, tv, tw, span, v_lo, v_hi, w_max)


class LatticeSolver(NothingToCompile):
    """The crowd solver of the module docstring: ``solve(ProblemData, Guess) -> SolveOutput``."""

    name = "lattice"

    def __init__(self, cfg: PlannerConfig) -> None:
        self.cfg = cfg
        self.n = cfg.prediction_horizon
        self.options = solver_options(cfg, LatticeOptions)
        self.profile = safety_profile(cfg, self.options)
        self.rng = np.random.default_rng(self.options.seed)
        o = self.options
        self.sigma = np.array([o.noise_v * cfg.v_max, o.noise_w * cfg.w_max])
        knots = min(o.knots, self.n)
        # linear interpolation from the knots to the steps: (N, K)
        at = np.linspace(0.0, knots - 1.0, self.n)
        lo = np.minimum(np.floor(at).astype(int), knots - 1)
        hi = np.minimum(lo + 1, knots - 1)
        frac = at - lo
        self.interp = np.zeros((self.n, knots))
        self.interp[np.arange(self.n), lo] += 1.0 - frac
        self.interp[np.arange(self.n), hi] += frac
        self._contact_steps = min(self.n, int(round(o.contact_time / cfg.dt)))
        self._compile()
        self._round_s = 0.0  # the duration of the latest MPPI round (s): whether the next one fits the deadline
        self._round_seen_s = 0.0  # the latest round as measured (s), for the record: _round_s decays when skipped

    def _compile(self) -> None:
        """The solver's kernels (rollouts, contacts) on the argument types of its solves, before the first one."""
        c = self.cfg
        u = np.zeros((1, self.n, 2))
        x = np.empty((1, self.n + 1, 5))
        _rollouts(u, frozen(np.zeros(5)), x, c.dt, c.tau_v, c.tau_w, c.tau_w * c.angular_accel_max, c.v_min, c.v_max,
                  c.w_max)
        one = np.zeros((1, self.n, 2))
        data = ProblemData(x0=np.zeros(5), u_prev=np.zeros(2), goal=np.ones(2), psi_ref=0.0, obs_mean=one,
                           obs_cov=np.broadcast_to(np.eye(2), (1, self.n, 2, 2)).copy(), obs_radius=np.ones(1),
                           static_xy=np.zeros((1, 2)), static_radius=np.ones(1))
        first_contacts(x, data, c.robot_radius, 1)
        _goal_seeking(np.zeros(5), np.ones(2), c, self.options)

    def _score(self, u: FloatArray, data: ProblemData, table: MapRiskTable | None,
               costed: ProblemData | None = None) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Project and roll out u (B, N, 2) in place; its states (B, N+1, 5), costs (B,) (inf if not finite),
        the steps of the contact look-ahead lost to a contact (B,) and ranks (B,): the cost plus ``_CONTACT_RANK``
        per lost step. The slacks and contacts are of ``data``, the cost terms of ``costed`` (default ``data``)."""
        x = np.empty((u.shape[0], self.n + 1, 5))
        c = self.cfg
        _rollouts(u, frozen(data.x0), x, c.dt, c.tau_v, c.tau_w,
                  c.tau_w * c.angular_accel_max, c.v_min, c.v_max, c.w_max)
        slacks = safety_violation(x, data, self.cfg, split=True) * self.profile[None, :, None]
        if self.options.speed_slack > 0:
            slacks[..., 0] *= 1.0 + self.options.speed_slack * np.abs(x[:, 1:, 3]) / c.v_max
        terms = evaluate_costs(x, u, data if costed is None else costed, self.cfg, table, slacks)
        total = np.asarray(sum(terms.values()), dtype=float)
        total = np.where(np.isfinite(total), total, np.inf)
        lost = self._contact_steps_lost(x, data)
        return x, total, lost, np.asarray(total + _CONTACT_RANK * lost, dtype=float)

    def _contact_steps_lost(self, x: FloatArray, data: ProblemData) -> FloatArray:
        """For rollouts x (B, N+1, 5): how many of the first ``contact_time`` s come at or after the rollout's
        first contact (``risk.first_contacts``), (B,)."""
        nc = self._contact_steps
        return (nc - first_contacts(x, data, self.cfg.robot_radius, nc)).astype(float)

    def solve(self, data: ProblemData, guess: Guess, deadline: float | None = None) -> SolveOutput:
        t0 = time.perf_counter()
        cfg, o, n = self.cfg, self.options, self.n
        stop_at = t0 + o.max_solve_ms / 1e3 if deadline is None else deadline
        scored = hypotheses(data, cfg, o)
        costed = standing_risk(scored, cfg, o)
        table = None
        if data.occupancy is not None and cfg.weights.map > 0:
            reach = reach_bound(data.x0, cfg) * n * cfg.dt + data.occupancy.resolution
            table = MapRiskTable(data, cfg, data.x0[:2], reach, factorised=True)
        keep = within_reach(scored, scored if costed is None else costed, cfg, table is None and cfg.weights.map > 0)
        report = scored
        if keep is not None:  # the rows that can change a number: the same ranks, a fraction of the work
            scored, costed = _rows(scored, keep), None if costed is None else _rows(costed, keep)
        brake = np.zeros((1, n, 2))
        brake[0, :, 0] = brake_speed(cfg)
        lattice = manoeuvres(data.x0, data.goal, cfg, o)
        labels = ["warm start", "brake"] + ["lattice"] * len(lattice)
        u = np.concatenate([np.asarray(guess.controls, dtype=float)[None], brake, lattice])
        t_score = time.perf_counter()
        x, cost, _, rank = self._score(u, scored, table, costed)
        now = time.perf_counter()
        lattice_ms = (now - t0) * 1e3
        # a round scores o.samples + 1 sequences: at least as long as that share of the lattice's scoring in this
        # solve (what makes this solve slow, e.g. a crowd that grew, makes its rounds slow too), and as the last
        # round measured
        round_s = max(self._round_s, (now - t_score) * (o.samples + 1) / len(u))
        k = int(np.argmin(rank))
        best_u, best_x, best_j, best_r, how = u[k].copy(), x[k].copy(), float(cost[k]), float(rank[k]), labels[k]
        iters = 0
        time_limited = False
        nominal = best_u
        for it in range(o.iterations):
            t_round = time.perf_counter()
            if t_round + round_s > stop_at:
                time_limited = True
                self._round_s *= 0.5  # a stall measured once does not skip the rounds of every later solve
                break
            iters = it + 1
            noise = self.rng.standard_normal((o.samples, self.interp.shape[1], 2)) * self.sigma
            samples = nominal[None] + np.matmul(self.interp, noise)  # (N, K) @ (S, K, 2): (S, N, 2)
            samples[0] = nominal
            xs, cs, lost, rs = self._score(samples, scored, table, costed)
            finite = np.isfinite(cs)
            if not finite.any():
                break
            k = int(np.argmin(rs))
            if rs[k] < best_r:
                best_u, best_x, how = samples[k].copy(), xs[k].copy(), "mppi"
                best_j, best_r = float(cs[k]), float(rs[k])
            # the weights: the samples of the best contact tier (the cost within it)
            cs = np.where(lost <= lost[k], cs, np.inf)
            finite = np.isfinite(cs)
            c = cs[finite]
            elite = np.partition(c, min(len(c) - 1, max(1, len(c) // 10)))
            lam = o.temperature * max(float(elite[min(len(c) - 1, max(1, len(c) // 10))] - c.min()), 1e-9)
            wts = np.where(finite, np.exp(-(cs - c.min()) / lam), 0.0)
            mean_u = np.tensordot(wts / wts.sum(), samples, axes=1)[None]
            mx, mc, _, mr = self._score(mean_u, scored, table, costed)
            if mr[0] < best_r:
                best_u, best_x, how = mean_u[0].copy(), mx[0].copy(), "mppi mean"
                best_j, best_r = float(mc[0]), float(mr[0])
            nominal = best_u
            round_s = self._round_s = self._round_seen_s = time.perf_counter() - t_round
        return rollout_output(best_x, best_u, best_j, report, cfg, t0=t0, message=how, iterations=iters,
                              time_limited=time_limited,
                              extra={"rollout": True, "candidates": len(u) + iters * (o.samples + 1),
                                     "lattice_ms": lattice_ms, "round_ms": self._round_seen_s * 1e3})
