"""Scenario suites: generators of randomized episodes, each a deterministic function of (suite, seed).

A suite is a TOML file (the built-in ones live in ``riskmpc/bench/suites/``; ``riskmpc bench --suite
FILE.toml`` takes any other) naming a *generator* and its parameters::

    name = "crossing10"
    description = "Circle crossing with 10 humans, robot invisible to them"
    generator = "crossing"          # paper | crossing | replay | orca | mixed
    base = "paper"                  # scenario giving the robot, sensor and planner settings
    steps = 200                     # episode budget K (the same for every planner)
    [params]                        # the generator's parameters (PaperParams, CrossingParams, ReplayParams,
                                    # OrcaCrowdParams, MixedParams)
    humans = 10
    [scenario]                      # optional overrides merged onto every generated ScenarioConfig
    planner = { weights = { risk = 20.0 } }

``make_episode(suite, seed)`` returns the episode's ``ScenarioConfig`` (world, planner, K, seed) and, for
crowds and replays, the obstacle source that replaces the scenario's moving obstacles. Generators:

* ``paper`` -- the paper's 20 x 20 m world (section 4) randomized: start and goal at opposite corners (one of
  the four diagonals, ``corner_margin`` from the walls), a random number (``movers``, inclusive range) of
  moving obstacles of the non-linear behaviours (waypoint walkers, sinusoidal weavers, stop-and-go, orbits;
  ``riskmpc.world.spec``) and of static discs and boxes (``static``). With probability ``route_fraction`` a
  mover is aimed at the robot's route: it passes a point of the start-goal line (lateral offset N(0, 0.5) m)
  at about the time the robot, driving at ``robot_speed``, gets there (times 0.7-1.3), crossing the route at
  90 +- 45 degrees; otherwise it moves anywhere. Static obstacles sit within +-``static_offset`` m of the
  route, at least ``static_gap`` m apart and ``clear_start``/``clear_goal`` m from the start and goal.
* ``crossing`` -- the circle-crossing protocol (``riskmpc.world.crowd``): ``humans`` humans moved by the
  social force model (pysocialforce), the robot crossing the circle from (c_x, c_y - R) to (c_x, c_y + R);
  ``visible`` makes the robot an agent the humans avoid.
* ``replay`` -- real pedestrians of ETH/UCY files (``data``: paths or ``ucy``/``ucy:NAME``), a recording and a
  time window drawn per episode, the route across the window's busiest area (``riskmpc.world.replay``).
* ``orca`` -- CrowdNav's protocol (Chen et al. 2019; ``riskmpc.world.orca`` documents it with its source):
  ``humans`` humans moved by ORCA (RVO2), set up by the circle crossing (``rule = "circle"``, radius 4 m) or
  the square crossing (``rule = "square"``, width 10 m), the robot crossing from (c_x, c_y - R) to
  (c_x, c_y + R) with R = ``circle_radius``; ``visible`` makes the robot an agent the humans avoid. The
  world's ``goal_tolerance`` is the robot radius (CrowdNav's success rule); the suite files set K =
  ceil(25 s / dt) = 167 steps (CrowdNav's time limit at the planner's dt = 0.15 s).
* ``mixed`` -- a mixed crowd on the ORCA source (``riskmpc.world.orca.mixed_crowd``): people standing,
  stop-and-go walkers, groups of 2-3 walking together, someone walking straight at the robot's start and
  ordinary ORCA walkers, their numbers, places and timings drawn per episode; the route as in ``orca``.

The random stream of a generator is ``numpy.random.default_rng([seed, tag])`` with a fixed tag per generator,
independent of the world's own stream (``run_episode(seed=seed)``: sensor and drive noise).
"""

from __future__ import annotations

import copy
import functools
import json
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from riskmpc.config import ConfigError, PlannerConfig, format_validation_error, merge_tables
from riskmpc.scenario import ScenarioConfig, load_config, validate_scenario

__all__ = [
    "CrossingParams",
    "Episode",
    "MixedParams",
    "OrcaCrowdParams",
    "PaperParams",
    "ReplayParams",
    "SuiteSpec",
    "builtin_suites",
    "load_suite",
    "make_episode",
    "parse_suite_arg",
]

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Range = tuple[NonNegFloat, NonNegFloat]
IntRange = tuple[Annotated[int, Field(ge=0)], Annotated[int, Field(ge=0)]]

_TAGS = {"paper": 0x9A7E, "crossing": 0xC055, "replay": 0x4E91, "orca": 0x0CA5, "mixed": 0x313D}


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


def _check_range(model: BaseModel, *names: str) -> None:
    for n in names:
        lo, hi = getattr(model, n)
        if lo > hi:
            raise ValueError(f"{n}: the lower end ({lo}) must not exceed the upper end ({hi})")


class PaperParams(_Model):
    """Parameters of the ``paper`` generator (lengths in m, speeds in m/s, times in s; ranges inclusive)."""

    size: tuple[PositiveFloat, PositiveFloat] = (20.0, 20.0)
    corner_margin: PositiveFloat = 1.4
    movers: IntRange = (4, 10)
    behaviours: list[Literal["waypoints", "sinusoid", "stop_and_go", "orbit", "constant_velocity"]] = Field(
        default=["waypoints", "sinusoid", "stop_and_go", "orbit"], min_length=1
    )
    speed: Range = (0.4, 0.8)
    mover_radius: Range = (0.3, 0.45)
    noise_std: NonNegFloat = 0.02
    route_fraction: Annotated[float, Field(ge=0, le=1)] = 1.0
    robot_speed: PositiveFloat = 1.0
    static: IntRange = (2, 5)
    static_radius: Range = (0.4, 0.9)
    box_side: Range = (0.6, 2.0)
    static_offset: NonNegFloat = 2.5
    static_gap: NonNegFloat = 1.2
    clear_start: NonNegFloat = 2.0
    clear_goal: NonNegFloat = 1.5

    @model_validator(mode="after")
    def _check(self) -> PaperParams:
        _check_range(self, "movers", "speed", "mover_radius", "static", "static_radius", "box_side")
        if self.speed[0] <= 0:
            raise ValueError(f"speed must be positive, got {self.speed}")
        if self.mover_radius[0] <= 0 or self.static_radius[0] <= 0 or self.box_side[0] <= 0:
            raise ValueError("mover_radius, static_radius and box_side must be positive")
        if 2 * self.corner_margin >= min(self.size):
            raise ValueError(f"corner_margin ({self.corner_margin}) is too large for the world {self.size}")
        return self


class CrossingParams(_Model):
    """Parameters of the ``crossing`` generator (CrowdNav's circle crossing; m, m/s)."""

    humans: Annotated[int, Field(ge=0, le=200)] = 5
    visible: bool = False
    circle_radius: PositiveFloat = 4.0
    radius: PositiveFloat = 0.3
    preferred_speed: PositiveFloat = 1.0
    discomfort: NonNegFloat = 0.2
    world_margin: PositiveFloat = 3.0  # world = square of side 2 (circle_radius + world_margin)
    social_force_factor: NonNegFloat | None = None  # None = pysocialforce's default (5.1)


class ReplayParams(_Model):
    """Parameters of the ``replay`` generator (``riskmpc.world.replay.replay_episode``; m, s, degrees)."""

    data: list[str] = Field(default=["ucy"], min_length=1)
    radius: PositiveFloat = 0.3
    route_length: PositiveFloat = 10.0
    min_route_length: PositiveFloat = 4.0
    angle_jitter_deg: Annotated[float, Field(ge=0, le=90)] = 30.0
    start_clearance: NonNegFloat = 0.9
    margin: PositiveFloat = 2.0
    min_present: NonNegFloat = 3.0


class OrcaCrowdParams(_Model):
    """Parameters of the ``orca`` generator (CrowdNav's protocol, ``riskmpc.world.orca``; m, m/s, s)."""

    humans: Annotated[int, Field(ge=0, le=200)] = 5
    rule: Literal["circle", "square"] = "circle"
    visible: bool = False
    circle_radius: PositiveFloat = 4.0  # the humans' circle and the robot's route (0, -R) -> (0, R)
    square_width: PositiveFloat = 10.0
    radius: PositiveFloat = 0.3
    preferred_speed: PositiveFloat = 1.0
    discomfort: NonNegFloat = 0.2
    world_margin: PositiveFloat = 3.0  # world = square of side 2 (extent + world_margin), extent R or w / 2
    # ORCA (CrowdNav's values)
    neighbor_dist: PositiveFloat = 10.0
    max_neighbors: Annotated[int, Field(ge=1)] = 10
    time_horizon: PositiveFloat = 5.0
    time_horizon_obst: PositiveFloat = 5.0
    radius_padding: NonNegFloat = 0.01


class MixedParams(_Model):
    """Parameters of the ``mixed`` generator (``riskmpc.world.orca.mixed_crowd``; counts are inclusive ranges;
    m, m/s, s)."""

    visible: bool = False
    circle_radius: PositiveFloat = 4.0
    radius: PositiveFloat = 0.3
    speed: Range = (0.8, 1.2)
    discomfort: NonNegFloat = 0.2
    standing: IntRange = (1, 3)
    standing_near_goal: Annotated[float, Field(ge=0, le=1)] = 0.5
    stop_and_go: IntRange = (1, 2)
    go_time: Range = (1.5, 4.0)
    stop_time: Range = (1.0, 3.0)
    groups: IntRange = (1, 2)
    group_size: tuple[Annotated[int, Field(ge=1)], Annotated[int, Field(ge=1)]] = (2, 3)
    group_spacing: PositiveFloat = 0.8
    chargers: IntRange = (1, 1)
    charger_distance: Range = (6.0, 9.0)
    walkers: IntRange = (2, 4)
    world_margin: PositiveFloat = 3.0

    @model_validator(mode="after")
    def _check(self) -> MixedParams:
        _check_range(self, "speed", "standing", "stop_and_go", "go_time", "stop_time", "groups", "group_size",
                     "chargers", "charger_distance", "walkers")
        if self.speed[0] <= 0 or self.go_time[0] <= 0 or self.stop_time[0] <= 0:
            raise ValueError("speed, go_time and stop_time must be positive")
        return self


_PARAMS: dict[str, type[_Model]] = {"paper": PaperParams, "crossing": CrossingParams, "replay": ReplayParams,
                                    "orca": OrcaCrowdParams, "mixed": MixedParams}


class SuiteSpec(_Model):
    """A validated suite: generator, its parameters, the base scenario, episode budget and overrides."""

    name: str
    description: str = ""
    generator: Literal["paper", "crossing", "replay", "orca", "mixed"]
    base: str = "paper"
    steps: Annotated[int, Field(ge=1)] = 300
    params: dict[str, Any] = {}
    scenario: dict[str, Any] = {}

    @model_validator(mode="after")
    def _check(self) -> SuiteSpec:
        _PARAMS[self.generator].model_validate(self.params)  # fails naming the key
        return self

    @property
    def parsed_params(self) -> Any:
        return _PARAMS[self.generator].model_validate(self.params)

    def to_json(self) -> str:
        """Canonical JSON (sorted keys) of the whole spec; two specs with the same JSON make the same episodes."""
        return json.dumps(self.model_dump(mode="json"), sort_keys=True)


@dataclass
class Episode:
    """One generated episode: its scenario, the obstacle source replacing the scenario's moving obstacles
    (``None``: use them), and a few facts about it (e.g. the number of movers) for the report."""

    scenario: ScenarioConfig
    obstacles: Any | None = None
    info: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- loading
def builtin_suites() -> dict[str, str]:
    """Built-in suite names and their one-line descriptions."""
    out: dict[str, str] = {}
    for entry in sorted(resources.files("riskmpc.bench").joinpath("suites").iterdir(), key=lambda p: p.name):
        if entry.name.endswith(".toml"):
            data = _parse(entry.read_text(encoding="utf-8"), entry.name)
            lines = str(data.get("description", "")).strip().splitlines()
            out[entry.name[: -len(".toml")]] = lines[0] if lines else ""
    return out


def _parse(text: str, source: str) -> dict[str, Any]:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not a valid TOML file: {exc}") from None
    return data


def _parse_value(text: str) -> Any:
    """A command-line override value with TOML semantics (10, 1.5, true, [1, 2], "x"); else the plain string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_suite_arg(arg: str) -> tuple[str, dict[str, Any]]:
    """Split ``NAME[:key=value,...]`` into the suite name (or path) and parameter overrides.

    ``crossing:humans=10,visible=true`` -> ("crossing", {"humans": 10, "visible": True}). A value holding
    commas must be written as a TOML array: ``data=["a.txt","b.txt"]``."""
    if not isinstance(arg, str) or not arg.strip():
        raise ValueError(f"--suite must name a suite, got {arg!r}")
    name, sep, rest = arg.partition(":")
    overrides: dict[str, Any] = {}
    if sep and rest:
        depth, cur, parts = 0, "", []
        for ch in rest:
            depth += ch in "[{"
            depth -= ch in "]}"
            if ch == "," and depth == 0:
                parts.append(cur)
                cur = ""
            else:
                cur += ch
        parts.append(cur)
        for part in parts:
            key, eq, value = part.partition("=")
            if not eq or not key.strip():
                raise ValueError(f"suite parameter {part!r} in {arg!r} must look like key=value")
            overrides[key.strip()] = _parse_value(value.strip())
    return name, overrides


def load_suite(name_or_path: str | Path, overrides: dict[str, Any] | None = None,
               data: list[str] | None = None) -> SuiteSpec:
    """Load a suite by built-in name or TOML path, with parameter ``overrides`` (merged into ``[params]``;
    ``steps`` and ``base`` replace the suite's top-level keys) and
    replay ``data`` files (the ``--data`` arguments). The suite's ``name`` gets the overrides appended
    (``crossing:humans=10``) so that results of different parameters are stored apart."""
    path = Path(str(name_or_path))
    if path.suffix == ".toml":
        if not path.is_file():
            raise ConfigError(f"suite file not found: {str(path)!r}")
        raw, source = _parse(path.read_text(encoding="utf-8"), str(path)), str(path)
    else:
        entry = resources.files("riskmpc.bench").joinpath("suites", f"{name_or_path}.toml")
        if not entry.is_file():
            known = ", ".join(builtin_suites())
            raise ConfigError(f"unknown suite {str(name_or_path)!r}: not a built-in ({known}) nor a .toml file")
        raw, source = _parse(entry.read_text(encoding="utf-8"), f"{name_or_path}.toml"), f"{name_or_path}.toml"
    raw.setdefault("name", path.stem)
    params = dict(raw.get("params", {}))
    suffix = []
    for k, v in (overrides or {}).items():
        if k in ("steps", "base"):  # top-level keys of the suite
            raw[k] = v
        else:
            params[k] = v
        suffix.append(f"{k}={json.dumps(v) if not isinstance(v, str) else v}")
    if data:
        if raw.get("generator") != "replay":
            raise ConfigError(f"{source}: --data is only for replay suites (generator = 'replay'), "
                              f"this suite's generator is {raw.get('generator')!r}")
        params["data"] = [str(d) for d in data]
    raw["params"] = params
    if suffix:
        raw["name"] = f"{raw['name']}:{','.join(suffix)}"
    try:
        spec = SuiteSpec.model_validate(raw)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None
    if spec.generator == "replay":
        from riskmpc.data.ethucy import resolve_data_args

        try:
            resolve_data_args(spec.parsed_params.data)
        except (ValueError, FileNotFoundError) as exc:
            raise ConfigError(f"{source}: params.data: {exc}") from None
    return spec


# --------------------------------------------------------------------------- generation
#: the planner keys that describe the robot rather than the planner: a suite takes them from its base scenario
ROBOT_KEYS = ("dt", "v_min", "v_max", "w_max", "angular_accel_max", "tau_v", "tau_w", "robot_radius",
              "goal_tolerance")


@functools.lru_cache(maxsize=8)
def _base(base: str) -> dict[str, Any]:
    return load_config(base).model_dump(mode="python")


def _scenario(spec: SuiteSpec, seed: int, world: dict[str, Any]) -> ScenarioConfig:
    """The base scenario with the generated world, the planner grid over the world, K and the seed."""
    d = copy.deepcopy(_base(spec.base))
    d["name"] = f"{spec.name}#{seed}"
    d["description"] = spec.description
    d["seed"] = int(seed)
    d["steps"] = spec.steps
    d["stop_at_goal"] = True
    d["world"] = merge_tables(d["world"], world)
    # the library's default planner on the base scenario's robot (its period, limits (28), lags and radius)
    robot = {k: d["planner"][k] for k in ROBOT_KEYS}
    d["planner"] = merge_tables(PlannerConfig().model_dump(mode="python"),
                                robot | {"grid": {"origin": (0.0, 0.0), "size": tuple(d["world"]["size"])}})
    if spec.scenario:
        d = merge_tables(d, spec.scenario)
    return validate_scenario(d, f"suite {spec.name!r}, seed {seed}")


def make_episode(spec: SuiteSpec, seed: int) -> Episode:
    """Episode ``seed`` of the suite: a deterministic function of (spec, seed)."""
    if not isinstance(spec, SuiteSpec):
        raise ValueError(f"spec must be a SuiteSpec (see load_suite), got {type(spec).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng([int(seed), _TAGS[spec.generator]])
    gen = {"paper": _paper, "crossing": _crossing, "replay": _replay, "orca": _orca, "mixed": _mixed}[spec.generator]
    return gen(spec, int(seed), rng)


def _unit(a: float) -> np.ndarray:
    return np.array([math.cos(a), math.sin(a)])


def _paper(spec: SuiteSpec, seed: int, rng: np.random.Generator) -> Episode:
    p: PaperParams = spec.parsed_params
    lx, ly = p.size
    m = p.corner_margin
    corners = [np.array(c) for c in ((m, m), (lx - m, m), (lx - m, ly - m), (m, ly - m))]
    i = int(rng.integers(4))
    start, goal = corners[i], corners[(i + 2) % 4]
    route = goal - start
    length = float(np.hypot(*route))
    along = route / length
    normal = np.array([-along[1], along[0]])
    route_angle = math.atan2(along[1], along[0])
    heading = route_angle + rng.uniform(-math.pi / 4, math.pi / 4)

    # static obstacles near the route
    statics: list[dict[str, Any]] = []
    placed: list[tuple[np.ndarray, float]] = []
    n_static = int(rng.integers(p.static[0], p.static[1] + 1))
    for _ in range(n_static):
        for _try in range(60):
            c = start + rng.uniform(0.15, 0.85) * route + rng.uniform(-p.static_offset, p.static_offset) * normal
            if rng.random() < 0.6:
                r = rng.uniform(*p.static_radius)
                shape: dict[str, Any] = {"kind": "circle", "center": (float(c[0]), float(c[1])), "radius": float(r)}
                bound = r
            else:
                w, h = rng.uniform(*p.box_side), rng.uniform(p.box_side[0], max(p.box_side[0], 0.5 * p.box_side[1]))
                shape = {"kind": "rectangle", "center": (float(c[0]), float(c[1])), "size": (float(w), float(h)),
                         "angle": float(rng.uniform(0.0, math.pi))}
                bound = 0.5 * math.hypot(w, h)
            if not (bound <= c[0] <= lx - bound and bound <= c[1] <= ly - bound):
                continue
            if np.hypot(*(c - start)) < bound + p.clear_start or np.hypot(*(c - goal)) < bound + p.clear_goal:
                continue
            if any(np.hypot(*(c - q)) < bound + rq + p.static_gap for q, rq in placed):
                continue
            statics.append(shape)
            placed.append((c, bound))
            break

    # movers
    movers: list[dict[str, Any]] = []
    n_movers = int(rng.integers(p.movers[0], p.movers[1] + 1))
    travel = length / p.robot_speed
    for _ in range(n_movers):
        kind = str(rng.choice(p.behaviours))
        speed = float(rng.uniform(*p.speed))
        radius = float(rng.uniform(*p.mover_radius))
        for _try in range(30):
            phi: float
            if rng.random() < p.route_fraction:
                s = rng.uniform(0.15, 0.9)
                cross = start + s * route + rng.normal(0.0, 0.5) * normal
                t_c = s * travel * rng.uniform(0.7, 1.3)
                phi = route_angle + math.pi / 2 + rng.uniform(-math.pi / 4, math.pi / 4) + math.pi * rng.integers(2)
            else:
                cross = np.array([rng.uniform(1.0, lx - 1.0), rng.uniform(1.0, ly - 1.0)])
                t_c = rng.uniform(0.0, travel)
                phi = rng.uniform(-math.pi, math.pi)
            spec_m = _mover(kind, cross, t_c, phi, speed, radius, p, rng)
            st = np.array(spec_m["start"])
            if np.hypot(*(st - start)) < p.clear_start + radius + 0.3 or np.hypot(*(st - goal)) < radius + 0.5:
                continue
            if any(np.hypot(*(st - q)) < radius + rq + 0.2 for q, rq in placed):
                continue
            movers.append(spec_m)
            break
    world = {
        "size": (lx, ly),
        "goal": (float(goal[0]), float(goal[1])),
        "robot": {"initial_state": (float(start[0]), float(start[1]), float(heading), 0.0, 0.0)},
        "static_obstacles": statics,
        "moving_obstacles": movers,
        "border": "reflect",
    }
    return Episode(_scenario(spec, seed, world), None, {"movers": len(movers), "static": len(statics)})


_WEAVE_LATERAL = 0.75  # peak lateral speed of a sinusoidal weaver, as a fraction of its forward speed


def _clip_point(q: np.ndarray, r: float, p: PaperParams) -> tuple[float, float]:
    lx, ly = p.size
    return float(np.clip(q[0], r, lx - r)), float(np.clip(q[1], r, ly - r))


def _mover(kind: str, cross: np.ndarray, t_c: float, phi: float, speed: float, radius: float,
           p: PaperParams, rng: np.random.Generator) -> dict[str, Any]:
    """A mover of ``kind`` that passes ``cross`` about ``t_c`` s after the start, moving along ``phi``."""
    u = _unit(phi)
    base: dict[str, Any] = {"kind": kind, "radius": radius, "noise_std": p.noise_std}
    if kind == "waypoints":
        half = rng.uniform(3.0, 6.0)
        a, b = _clip_point(cross - half * u, radius, p), _clip_point(cross + half * u, radius, p)
        st = _clip_point(cross - min(speed * t_c, half) * u, radius, p)
        return base | {"start": st, "waypoints": [b, a], "speed": speed, "max_turn_rate": 1.5, "loop": True}
    if kind == "sinusoid":
        amp, period, phase = rng.uniform(0.5, 1.5), rng.uniform(4.0, 8.0), rng.uniform(0.0, 2 * math.pi)
        # the weave's peak lateral speed 2 pi A / T at most 0.75 of the forward speed: the peak speed stays
        # within 1.25 x ``speed`` (pedestrian-like, slower than the robot), as the suite promises
        period = max(period, 2 * math.pi * amp / (_WEAVE_LATERAL * speed))
        st = _clip_point(cross - speed * t_c * u, radius, p)
        return base | {"start": st, "velocity": (float(speed * u[0]), float(speed * u[1])), "amplitude": amp,
                       "period": period, "phase": phase}
    if kind == "stop_and_go":
        go, stop = rng.uniform(2.0, 4.0), rng.uniform(1.0, 3.0)
        st = _clip_point(cross - speed * t_c * go / (go + stop) * u, radius, p)
        return base | {"start": st, "velocity": (float(speed * u[0]), float(speed * u[1])), "go_time": go,
                       "stop_time": stop, "phase": float(rng.uniform(0.0, go + stop))}
    if kind == "orbit":
        r_orbit = rng.uniform(1.5, 3.0)
        omega = speed / r_orbit * (1.0 if rng.random() < 0.5 else -1.0)
        theta_c = rng.uniform(-math.pi, math.pi)
        center = cross - r_orbit * _unit(theta_c)
        st_orbit = center + r_orbit * _unit(theta_c - omega * t_c)
        lx, ly = p.size
        center = np.clip(center, 0.0, [lx, ly])
        st_c = _clip_point(st_orbit, radius, p)
        return base | {"start": st_c, "center": (float(center[0]), float(center[1])), "angular_speed": float(omega)}
    # constant velocity (eq. (9))
    st = _clip_point(cross - speed * t_c * u, radius, p)
    return base | {"start": st, "velocity": (float(speed * u[0]), float(speed * u[1]))}


def _crossing(spec: SuiteSpec, seed: int, rng: np.random.Generator) -> Episode:
    from riskmpc.world.crowd import CrowdObstacles, circle_crossing

    p: CrossingParams = spec.parsed_params
    c, start, goal, world = _route_world(p.circle_radius, p.world_margin, p.circle_radius)
    robot_radius = float(_base(spec.base)["world"]["robot"]["radius"])
    starts, goals = circle_crossing(
        p.humans, rng, center=(float(c[0]), float(c[1])), circle_radius=p.circle_radius, radius=p.radius,
        preferred_speed=p.preferred_speed, discomfort=p.discomfort, robot_start=(float(start[0]), float(start[1])),
        robot_goal=(float(goal[0]), float(goal[1])), robot_radius=robot_radius,
    )
    scenario = _scenario(spec, seed, world)
    crowd = CrowdObstacles(starts, goals, scenario.world.dt, radius=p.radius, preferred_speed=p.preferred_speed,
                           robot_visible=p.visible, robot_goal=(float(goal[0]), float(goal[1])),
                           social_force_factor=p.social_force_factor)
    return Episode(scenario, crowd, {"humans": p.humans, "visible": p.visible})


_PLACEMENT_ATTEMPTS = 100  # fresh starts of a crowd's rejection sampling before giving up


def _route_world(extent: float, margin: float, route_half: float) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                          dict[str, Any]]:
    """A square world of side 2 (extent + margin) (m) with the robot crossing its centre c from (c_x, c_y -
    route_half) to (c_x, c_y + route_half), heading north: (c, start, goal, world table)."""
    side = 2.0 * (extent + margin)
    c = np.array([side / 2, side / 2])
    start = c + np.array([0.0, -route_half])
    goal = c + np.array([0.0, route_half])
    world = {
        "size": (side, side),
        "goal": (float(goal[0]), float(goal[1])),
        "robot": {"initial_state": (float(start[0]), float(start[1]), math.pi / 2, 0.0, 0.0)},
        "static_obstacles": [],
        "moving_obstacles": [],
        "border": "none",
    }
    return c, start, goal, world


def _orca(spec: SuiteSpec, seed: int, rng: np.random.Generator) -> Episode:
    from riskmpc.extern import OrcaParams
    from riskmpc.world.crowd import circle_crossing
    from riskmpc.world.orca import OrcaCrowd, square_crossing

    p: OrcaCrowdParams = spec.parsed_params
    extent = p.circle_radius if p.rule == "circle" else max(p.circle_radius, 0.5 * p.square_width)
    c, start, goal, world = _route_world(extent, p.world_margin, p.circle_radius)
    robot_radius = float(_base(spec.base)["world"]["robot"]["radius"])
    world["goal_tolerance"] = robot_radius  # CrowdNav: success when |p - g| < the robot radius
    s_xy, g_xy, c_xy = (float(start[0]), float(start[1])), (float(goal[0]), float(goal[1])), (float(c[0]), float(c[1]))
    # CrowdNav's rejection loop never gives up; one human after another can leave no room for the next (20
    # humans on the 4 m circle: a quarter of the draws), so a stuck placement starts again, from the same stream
    for attempt in range(_PLACEMENT_ATTEMPTS):
        try:
            if p.rule == "circle":
                starts, goals = circle_crossing(
                    p.humans, rng, center=c_xy, circle_radius=p.circle_radius, radius=p.radius,
                    preferred_speed=p.preferred_speed, discomfort=p.discomfort, robot_start=s_xy, robot_goal=g_xy,
                    robot_radius=robot_radius, max_tries=2000,
                )
            else:
                starts, goals = square_crossing(
                    p.humans, rng, center=c_xy, square_width=p.square_width, radius=p.radius,
                    discomfort=p.discomfort, robot_start=s_xy, robot_goal=g_xy, robot_radius=robot_radius,
                    max_tries=2000,
                )
            break
        except ValueError:
            if attempt == _PLACEMENT_ATTEMPTS - 1:
                raise
    scenario = _scenario(spec, seed, world)
    orca = OrcaParams(neighbor_dist=p.neighbor_dist, max_neighbors=p.max_neighbors, time_horizon=p.time_horizon,
                      time_horizon_obst=p.time_horizon_obst, radius_padding=p.radius_padding)
    crowd = OrcaCrowd(starts, goals, scenario.world.dt, radius=p.radius, preferred_speed=p.preferred_speed,
                      robot_visible=p.visible, params=orca)
    return Episode(scenario, crowd, {"humans": p.humans, "visible": p.visible, "rule": p.rule})


def _mixed(spec: SuiteSpec, seed: int, rng: np.random.Generator) -> Episode:
    from riskmpc.world.orca import OrcaCrowd, mixed_crowd

    p: MixedParams = spec.parsed_params
    extent = max(p.circle_radius, p.charger_distance[1] - p.circle_radius)
    c, start, goal, world = _route_world(extent, p.world_margin, p.circle_radius)
    robot_radius = float(_base(spec.base)["world"]["robot"]["radius"])
    world["goal_tolerance"] = robot_radius
    layout = mixed_crowd(
        rng, robot_start=(float(start[0]), float(start[1])), robot_goal=(float(goal[0]), float(goal[1])),
        robot_radius=robot_radius, center=(float(c[0]), float(c[1])), circle_radius=p.circle_radius,
        radius=p.radius, speed=p.speed, discomfort=p.discomfort, standing=p.standing,
        standing_near_goal=p.standing_near_goal, stop_and_go=p.stop_and_go, go_time=p.go_time,
        stop_time=p.stop_time, groups=p.groups, group_size=p.group_size, group_spacing=p.group_spacing,
        chargers=p.chargers, charger_distance=p.charger_distance, walkers=p.walkers,
    )
    scenario = _scenario(spec, seed, world)
    crowd = OrcaCrowd(layout.starts, layout.goals, scenario.world.dt, radius=p.radius,
                      preferred_speed=layout.speeds, robot_visible=p.visible, behaviours=layout.behaviours)
    info: dict[str, Any] = {"humans": int(layout.starts.shape[0]), "visible": p.visible, **layout.counts}
    return Episode(scenario, crowd, info)


@functools.lru_cache(maxsize=4)
def _recordings(data: tuple[str, ...]) -> tuple[Any, ...]:
    from riskmpc.data.ethucy import load_recordings

    return tuple(load_recordings(list(data)))


def _replay(spec: SuiteSpec, seed: int, rng: np.random.Generator) -> Episode:
    from riskmpc.world.replay import ReplayObstacles, replay_episode

    p: ReplayParams = spec.parsed_params
    recs = _recordings(tuple(p.data))
    dt = float(_base(spec.base)["world"]["dt"])
    rec = recs[int(rng.integers(len(recs)))]
    task = replay_episode(
        rec, spec.steps, dt, rng, route_length=p.route_length, min_route_length=p.min_route_length,
        angle_jitter=math.radians(p.angle_jitter_deg), start_clearance=p.start_clearance, margin=p.margin,
        min_present=p.min_present,
    )
    world = {
        "size": task.size,
        "goal": (float(task.goal[0]), float(task.goal[1])),
        "robot": {"initial_state": (float(task.start[0]), float(task.start[1]), task.heading, 0.0, 0.0)},
        "static_obstacles": [],
        "moving_obstacles": [],
        "border": "none",
    }
    scenario = _scenario(spec, seed, world)
    source = ReplayObstacles(task.positions, dt, p.radius)
    info = {"recording": task.recording, "t0": task.t0, "pedestrians": len(task.ids),
            "route_length": float(np.hypot(*(task.goal - task.start)))}
    return Episode(scenario, source, info)
