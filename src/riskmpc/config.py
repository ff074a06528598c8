"""The planner's configuration (pydantic, ``extra="forbid"``, frozen after load): ``PlannerConfig`` and its parts.

Nothing of the simulator is here (``riskmpc.scenario`` holds the scenario, world plus planner, and
``load_config``). Unknown keys, wrong types and contradictory values fail with a ``ConfigError`` whose message
names the key and the value. The solver's options are one model per solver type (``SolverConfig``).
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, ValidationError, field_validator, model_validator

__all__ = [
    "SOLVER_TYPES",
    "LatticeOptions",
    "AcadosOptions",
    "ConfigError",
    "FatropOptions",
    "Finite",
    "FrozenModel",
    "GridConfig",
    "IpoptOptions",
    "NlpSolverOptions",
    "NonNegFloat",
    "OnlineCalibrationConfig",
    "PlannerConfig",
    "PositiveFloat",
    "PredictorConfig",
    "RiskConfig",
    "SamplingOptions",
    "SolverConfig",
    "SolverOptions",
    "Weights",
    "format_validation_error",
    "merge_tables",
    "planner_config",
    "solver_options",
]


class ConfigError(ValueError):
    """A scenario or planner configuration is invalid; the message names the key and the value."""


class FrozenModel(BaseModel):
    """A configuration table: unknown keys fail, defaults are validated, frozen after validation."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class Weights(FrozenModel):
    """Weights of the functional (26)-(27). Matrices are diagonal; Q and P act on the reduced error
    (7) [eX, eY, e_psi], R and S on [v_cmd, w_cmd] and its increment."""

    Q: tuple[NonNegFloat, NonNegFloat, NonNegFloat] = (4.0, 4.0, 0.3)
    R: tuple[NonNegFloat, NonNegFloat] = (0.05, 0.05)
    S: tuple[NonNegFloat, NonNegFloat] = (0.5, 0.5)
    P: tuple[NonNegFloat, NonNegFloat, NonNegFloat] = (20.0, 20.0, 0.0)
    risk: NonNegFloat = 17.5  # w_r of (26)
    # rho of (27) (the paper: 1.0). Small by default: the map's D/U Gaussians of every person, summed over the
    # horizon, otherwise outweigh the goal next to people standing and park the robot (docs/solvers.md).
    map: NonNegFloat = 0.05


class RiskConfig(FrozenModel):
    """Collision risk (21)-(25), the risk map (16)-(18) and the safety constraints (29)/(30)."""

    d_margin: NonNegFloat = 0.1  # (22)
    epsilon: PositiveFloat = 0.05  # epsilon of (23)
    c_max: PositiveFloat = 200.0  # C_max of (24)
    k_sigma: NonNegFloat = 1.0  # reliability coefficient k of (25)
    # None = the paper's (23) exactly (every obstacle counts at any distance); a number z_c truncates it
    # continuously: C = max(0, 1/(z + eps) - 1/(z_c + eps)) for z = d_eff - d_safe > 0
    # (the default: 0.2 m; the paper scenario: inf, written as None when read)
    influence_distance: PositiveFloat | None = 0.2
    constraint: Literal["chance", "inflated", "none"] = "chance"  # (30), (29), or risk cost only
    chance_epsilon: Annotated[float, Field(gt=0, lt=0.5)] = 0.05  # epsilon of (30)
    slack_weight: PositiveFloat = 1.0e4  # exact L1 penalty on the moving-obstacle safety slack
    static_slack_weight: PositiveFloat = 1.0e5  # exact L1 penalty on the static-point safety slack
    alpha: NonNegFloat = 1.0  # (16) occupancy weight
    beta: NonNegFloat = 0.5  # (16) dynamic-risk weight
    gamma: NonNegFloat = 0.5  # (16) uncertainty weight
    sigma_d: PositiveFloat = 0.5  # (17) m
    sigma_u: PositiveFloat = 0.7  # (18) m
    static_points: Annotated[int, Field(ge=0, le=200)] = 24  # occupied cells treated as static obstacles
    static_point_spacing: PositiveFloat = 0.3  # m, minimum spacing of those points
    scan_points: bool = True  # also use this step's scan hits (off tracked obstacles) as static points
    scan_point_radius: NonNegFloat = 0.05  # m, radius given to a scan hit (range noise, beam spacing)
    occupied_threshold: Annotated[float, Field(gt=0.5, lt=1.0)] = 0.65

    @field_validator("influence_distance", mode="before")
    @classmethod
    def _infinite_is_none(cls, value: Any) -> Any:
        """``inf`` (the only way a TOML file can ask for the paper's untruncated (23)) means None."""
        return None if isinstance(value, float) and value == math.inf else value


class GridConfig(FrozenModel):
    """Planner-side occupancy grid, log-odds update (15)."""

    origin: tuple[Finite, Finite] = (0.0, 0.0)
    size: tuple[PositiveFloat, PositiveFloat] = (20.0, 20.0)
    resolution: PositiveFloat = 0.2
    prior: Annotated[float, Field(gt=0, lt=1)] = 0.5  # p_0(c)
    p_hit: Annotated[float, Field(gt=0.5, lt=1)] = 0.7  # inverse sensor model, cell at the range reading
    p_free: Annotated[float, Field(gt=0, lt=0.5)] = 0.35  # inverse sensor model, cells the beam crossed
    l_min: Finite = -4.0
    l_max: Finite = 4.0
    # the window moves with the robot: re-centred on it, by whole cells, whenever the robot is more than a quarter
    # of the window off its centre (what leaves the window is forgotten, what enters it is p_0); False: fixed at
    # origin (the simulator's worlds, which the window covers)
    follow: bool = False

    @model_validator(mode="after")
    def _check(self) -> GridConfig:
        if self.l_min >= self.l_max:
            raise ValueError(f"l_min ({self.l_min}) must be below l_max ({self.l_max})")
        return self


class SolverOptions(FrozenModel):
    """The options every solver has: its time budget and whether a failure raises; the options of each solver
    type below extend them (``SolverConfig``)."""

    # time budget of one planning step (perception, the solve and its retry); over it the best rollout or
    # fallback (docs/realtime.md)
    max_solve_ms: PositiveFloat = 250.0
    strict: bool = False  # raise instead of falling back
    # a solve that has not returned this long after the step's deadline is abandoned: the step brakes
    hang_ms: PositiveFloat = 1000.0

    @model_validator(mode="before")
    @classmethod
    def _without_other_solvers_keys(cls, data: Any) -> Any:
        """Drop the keys of the other solvers' options, so that switching ``type`` (an override of a file or of
        a dumped configuration) keeps the rest valid; a key no solver knows still fails."""
        if isinstance(data, dict):
            own = set(cls.model_fields)
            return {k: v for k, v in data.items() if k in own or k not in _SOLVER_KEYS}
        return data


class NlpSolverOptions(SolverOptions):
    """The options of the solvers of the stage NLP (ipopt, fatrop, acados)."""

    max_iter: Annotated[int, Field(ge=1)] = 80
    tolerance: PositiveFloat = 1.0e-4
    constraint_slots: Annotated[int, Field(ge=0, le=256)] = 12  # safety constraints per step, most threatening first
    codegen: bool = True  # compile the NLP to C (cached on disk) once it has been solved codegen_after times
    codegen_after: Annotated[int, Field(ge=0)] = 10
    codegen_dir: str | None = None  # default $RISKMPC_CACHE_DIR or ~/.cache/riskmpc/codegen


class IpoptOptions(NlpSolverOptions):
    """The stage NLP solved by IPOPT (``riskmpc.planning.solvers.interior_point``)."""

    type: Literal["ipopt"] = "ipopt"
    ipopt_options: dict[str, float | int | str] = {}  # passed to IPOPT over riskmpc's defaults ("mu_init": 1e-4, ...)


class FatropOptions(NlpSolverOptions):
    """The stage NLP solved by fatrop, which exploits its stage structure."""

    type: Literal["fatrop"] = "fatrop"
    fatrop_options: dict[str, float | int | str | bool] = {}  # passed to fatrop over riskmpc's defaults


class AcadosOptions(NlpSolverOptions):
    """The stage NLP as an acados OCP (experimental, ``make acados``; ``riskmpc.planning.solvers.acados``): one
    real-time iteration per step ("rti") or SQP ("sqp", up to max_iter)."""

    type: Literal["acados"] = "acados"
    acados_mode: Literal["rti", "sqp"] = "rti"
    # a plan whose rollout breaks a safety constraint by more than this (m) competes with the warm start and
    # braking on the exact cost; math.inf: never
    acados_guard: Annotated[float, Field(ge=0)] = 1.0e-3
    acados_extra_iterations: Annotated[int, Field(ge=0, le=50)] = 0  # more RTI steps while the guard is broken
    acados_shift_multipliers: bool = True  # shift acados' multipliers with the primal warm start (else keep them)
    acados_options: dict[str, float | int | str] = {}  # acados solver_options over riskmpc's defaults


class SamplingOptions(SolverOptions):
    """MPPI on the exact piecewise cost (``riskmpc.planning.solvers.mppi``)."""

    type: Literal["sampling"] = "sampling"
    samples: Annotated[int, Field(ge=8)] = 1024
    iterations: Annotated[int, Field(ge=1)] = 3
    temperature: PositiveFloat = 1.0
    noise_v: PositiveFloat = 0.3
    noise_w: PositiveFloat = 0.6
    seed: int = 0


class LatticeOptions(SolverOptions):
    """The crowd solver (``riskmpc.planning.solvers.lattice``): a lattice of manoeuvres and MPPI refinements on
    the exact cost, with stopping people, bounded inflation and time-weighted safety."""

    type: Literal["lattice"] = "lattice"
    max_solve_ms: PositiveFloat = 60.0  # the MPPI rounds stop when it is spent; the lattice is always scored
    speeds: tuple[NonNegFloat, ...] = (1.0, 0.6, 0.3, 0.0)  # of v_max, the constant arcs' v_cmd
    turn_rates: tuple[NonNegFloat, ...] = (0.0, 0.15, 0.35, 0.65, 1.0)  # of w_max, both signs
    turn_times: tuple[PositiveFloat, ...] = (0.3, 0.6, 1.0)  # s, turns before going straight
    goal_gains: tuple[PositiveFloat, ...] = (1.5, 3.0)  # rad/s per rad, the goal-seeking candidates
    samples: Annotated[int, Field(ge=2)] = 96
    iterations: Annotated[int, Field(ge=0)] = 2
    knots: Annotated[int, Field(ge=2)] = 5
    noise_v: PositiveFloat = 0.25  # of v_max
    noise_w: PositiveFloat = 0.35  # of w_max
    temperature: PositiveFloat = 1.0  # of the spread of the best tenth of the costs
    stop_time: NonNegFloat = 0.4  # s, tau of the stopping hypothesis; 0: none
    inflation_cap: PositiveFloat = 0.3  # m, the largest margin of a walking person's covariance
    standing_cap: NonNegFloat = 0.1  # m, the largest margin of a standing person's
    hard_time: NonNegFloat = 1.5  # s, the safety penalty at full weight up to here
    discount: Annotated[float, Field(gt=0, le=1)] = 0.9  # per step after hard_time
    # the moving-obstacle slack of step i weighs 1 + speed_slack |v_i| / v_max: breaking a person's safety
    # constraint at speed costs more than doing it slowly (0: the paper's penalty; see docs/solvers.md)
    speed_slack: NonNegFloat = 2.0
    # s: a plan whose rollout touches a predicted person (or static point) within this look-ahead loses to every
    # plan that touches later or never (then the cost decides); 0: the cost alone
    contact_time: NonNegFloat = 1.0
    # m: the collision risk (23) of a person standing (slower than 0.1 m/s) by the goal (their disc within 1 m of
    # it) counts from this much closer (their safe distance d_safe of (22) in the risk term reduced by it; the
    # safety constraint keeps it), so that the goal can be reached; 0: the paper's risk for everyone
    standing_risk_shift: NonNegFloat = 0.15
    seed: int = 0


_SOLVER_OPTIONS: dict[str, type[SolverOptions]] = {
    "lattice": LatticeOptions, "ipopt": IpoptOptions, "fatrop": FatropOptions, "acados": AcadosOptions,
    "sampling": SamplingOptions,
}
SOLVER_TYPES: tuple[str, ...] = tuple(_SOLVER_OPTIONS)
_SOLVER_KEYS = frozenset(k for c in _SOLVER_OPTIONS.values() for k in c.model_fields)


def _solver_type(value: Any) -> str:
    """The ``type`` of a solver table or options object (default "lattice")."""
    if isinstance(value, dict):
        return str(value.get("type", "lattice"))
    return str(getattr(value, "type", "lattice"))


#: The MPC solver's options, one model per ``type`` (the same key names and defaults as one flat table):
#: ``ipopt`` and ``fatrop`` solve the same stage-wise NLP (gradient-based interior points; fatrop exploits the
#: stage structure), ``acados`` the same NLP as an acados OCP by real-time iterations, ``sampling`` is MPPI on
#: the exact piecewise cost.
SolverConfig = Annotated[
    Annotated[IpoptOptions, Tag("ipopt")] | Annotated[FatropOptions, Tag("fatrop")]
    | Annotated[AcadosOptions, Tag("acados")] | Annotated[SamplingOptions, Tag("sampling")]
    | Annotated[LatticeOptions, Tag("lattice")],
    Discriminator(_solver_type, custom_error_type="solver_type",
                  custom_error_message="Input should be " + ", ".join(map(repr, SOLVER_TYPES[:-1]))
                  + f" or {SOLVER_TYPES[-1]!r}"),
]


class OnlineCalibrationConfig(FrozenModel):
    """Online conformal calibration of the predicted covariances (``riskmpc.prediction.online``). Off by
    default in the planner until its closed-loop benchmark is in (``riskmpc predict-eval`` evaluates with it)."""

    enabled: bool = False
    level: Annotated[float, Field(gt=0, lt=1)] | None = None  # calibrated ellipse; None: 1 - risk.chance_epsilon
    gamma: NonNegFloat = 0.005  # ACI step per score (log units)
    window: Annotated[int, Field(ge=1)] = 200  # scores per group and step in the sliding-window quantile
    min_scores: Annotated[int, Field(ge=1)] = 10  # before: the predictor's own covariance
    track_weight: Annotated[float, Field(ge=0, le=1)] = 0.0  # per-track factor's weight per score (0: off)
    young_points: Annotated[int, Field(ge=1)] = 8  # tracks with fewer observations form their own group
    widen_only: bool = False  # issue max(scale, 1): never narrower than the predictor's own ellipses


class PredictorConfig(FrozenModel):
    type: Literal["cv", "none", "neural"] = "cv"
    model: str | None = None  # path to a checkpoint for "neural"; None = the shipped model
    # CV process noise: white acceleration spectral density (m^2/s^3); 0.05 calibrated on the UCY pedestrians (95 %
    # ellipses cover 0.97 at dt = 0.15 s, 1.8 s ahead), the paper scenario 0.5
    accel_noise: PositiveFloat = 0.05
    position_noise: PositiveFloat = 0.05  # std of observed positions (m)
    initial_speed_std: PositiveFloat = 1.0  # prior std of velocity for a one-point track (m/s)
    max_history: Annotated[int, Field(ge=1)] = 20
    online_calibration: OnlineCalibrationConfig = OnlineCalibrationConfig()


class PlannerConfig(FrozenModel):
    """Everything the planner needs, and nothing of the simulator."""

    dt: PositiveFloat = 0.15
    prediction_horizon: Annotated[int, Field(ge=1, le=200)] = 25  # N_p (3.75 s; the paper: 12)
    control_horizon: Annotated[int, Field(ge=1, le=200)] | None = None  # N_c; None = N_p
    v_min: Finite = 0.0
    v_max: PositiveFloat = 1.25
    w_max: PositiveFloat = 1.5  # |w| <= w_max, (28)
    angular_accel_max: PositiveFloat = 4.0  # |(w_{i} - w_{i-1}) / dt| <= a_max, (28)
    tau_v: PositiveFloat = 0.3
    tau_w: PositiveFloat = 0.2
    robot_radius: PositiveFloat = 0.3
    goal_tolerance: PositiveFloat = 0.15
    weights: Weights = Weights()
    risk: RiskConfig = RiskConfig()
    grid: GridConfig = GridConfig()
    solver: SolverConfig = LatticeOptions()
    predictor: PredictorConfig = PredictorConfig()

    @property
    def w_min(self) -> float:
        return -self.w_max

    @property
    def horizon_control(self) -> int:
        return self.control_horizon or self.prediction_horizon

    @model_validator(mode="after")
    def _check(self) -> PlannerConfig:
        if self.v_min >= self.v_max:
            raise ValueError(f"v_min ({self.v_min}) must be below v_max ({self.v_max})")
        if self.dt > self.tau_v or self.dt > self.tau_w:
            raise ValueError(
                f"dt ({self.dt}) must not exceed tau_v ({self.tau_v}) or tau_w ({self.tau_w}):"
                " the Euler-discretised actuator lag of (4) would overshoot"
            )
        if self.control_horizon is not None and self.control_horizon > self.prediction_horizon:
            raise ValueError(
                f"control_horizon ({self.control_horizon}) must not exceed"
                f" prediction_horizon ({self.prediction_horizon})"
            )
        return self


def format_validation_error(err: ValidationError, source: str) -> str:
    """One line per problem: ``source: key.path: message (got value)``."""
    lines = []
    for e in err.errors():
        where = e["loc"]  # without the solver's union tag: solver.typo, not solver.ipopt.typo
        loc = ".".join(str(p) for i, p in enumerate(where)
                       if not (i and where[i - 1] == "solver" and p in SOLVER_TYPES)) or "<root>"
        msg = e["msg"]
        value = e.get("input")
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        elif e["type"] == "solver_type" and isinstance(value, dict):  # the union's tag: name the key itself
            loc, value = f"{loc}.type", value.get("type")
        lines.append(f"{source}: {loc}: {msg} (got {value!r})")
    return "; ".join(lines)


def planner_config(data: dict[str, Any] | None = None, **kwargs: Any) -> PlannerConfig:
    """Build a validated ``PlannerConfig`` from a dict and/or keyword arguments."""
    merged = merge_tables(dict(data or {}), kwargs)
    try:
        return PlannerConfig.model_validate(merged)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, "planner")) from None


def merge_tables(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Deep merge of ``over`` onto a copy of ``base``: tables (dicts) merge key by key, everything else
    replaces. How overrides apply to a scenario or planner configuration."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge_tables(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


S = TypeVar("S", bound=SolverOptions)


def solver_options(cfg: PlannerConfig, kind: type[S]) -> S:
    """``cfg.solver`` as the options ``kind`` (``SamplingOptions``, ``NlpSolverOptions``, ...): itself when it is
    one, else ``kind`` with its defaults and the keys both have (``max_solve_ms``, ``strict``, ...), as a solver
    of one type built on the configuration of another sees it."""
    sc = cfg.solver
    if isinstance(sc, kind):
        return sc
    return kind.model_validate(sc.model_dump(exclude={"type"}))
