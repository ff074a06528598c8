"""What a perfect prediction would buy: the default planner with its predictor's means replaced by the true
future positions of the people, paired against the same planner with its own constant-velocity prediction.

    python examples/oracle_prediction.py --suite mixed --seed 1000 --episodes 200   # needs the bench extra

Only for suites whose people do not react to the robot (the invisible crowds, the UCY replay): their future is
computed beforehand by stepping a second copy of the episode's obstacle source. The oracle keeps the CV
covariances (and so the planner's margins); only the means are exact. Prints reached / collision / timeout with
Wilson 95 % intervals, and the seeds whose collision came or went.
"""

from __future__ import annotations

import argparse
from multiprocessing import Pool
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from riskmpc.bench.planners import parse_planner, planner_config_for
from riskmpc.bench.stats import wilson_interval
from riskmpc.bench.suites import load_suite, make_episode
from riskmpc.planning.planner import Planner
from riskmpc.prediction.registry import make_predictor
from riskmpc.types import Prediction, Track
from riskmpc.world.simulator import run_episode
from riskmpc.world.source import step_positions


class OraclePredictor:
    """The means of ``base``'s prediction replaced by ``truth`` (K, J, 2): the true positions at every step of
    the episode, the row of track id j at time t being truth[round(t / dt) + i + 1, j]."""

    name = "oracle"

    def __init__(self, base: Any, truth: np.ndarray, dt: float) -> None:
        self.base, self.truth, self.dt = base, truth, dt

    def predict(self, tracks: list[Track], horizon: int, dt: float, now: float | None = None) -> Prediction:
        p = self.base.predict(tracks, horizon, dt, now=now)
        mean = np.array(p.mean)
        last = self.truth.shape[0] - 1
        for row, track in enumerate(tracks):
            k = int(round((track.times[-1] if now is None else now) / self.dt))
            for i in range(horizon):
                q = self.truth[min(k + i + 1, last), track.id]
                if np.all(np.isfinite(q)):
                    mean[row, i] = q
        return Prediction(mean=mean, cov=p.cov, ids=p.ids, radii=p.radii, dt=p.dt, sources=p.sources)

    def reset(self) -> None:
        if hasattr(self.base, "reset"):
            self.base.reset()


def episode(args: tuple[str, int, bool]) -> str:
    suite_name, seed, oracle = args
    suite = load_suite(suite_name)
    spec = parse_planner("mpc-cv")
    ep = make_episode(suite, seed)
    if ep.obstacles is None or getattr(ep.obstacles, "robot_visible", False):
        raise SystemExit(f"suite {suite_name}: the oracle needs people who do not react to the robot")
    cfg = planner_config_for(spec, ep.scenario.planner)
    scenario = ep.scenario.model_copy(update={"planner": cfg})
    predictor: Any = make_predictor(cfg)
    if oracle:
        source = make_episode(suite, seed).obstacles
        source.reset(np.random.default_rng(seed))
        truth = step_positions(source, scenario.steps + cfg.prediction_horizon + 1)
        predictor = OraclePredictor(predictor, truth, cfg.dt)
    log = run_episode(scenario, Planner(cfg, predictor=predictor), seed=seed, obstacles=ep.obstacles)
    return str(log.outcome)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--suite", default="mixed")
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args()
    seeds = list(range(a.seed, a.seed + a.episodes))
    tasks = [(a.suite, s, o) for s in seeds for o in (False, True)]
    with Pool(a.workers) as pool:
        out = list(tqdm(pool.imap(episode, tasks), total=len(tasks), desc=a.suite))
    runs = {"mpc-cv": out[0::2], "mpc-cv, true means": out[1::2]}
    n = len(seeds)
    for name, outcomes in runs.items():
        parts = []
        for what in ("reached", "collision", "timeout"):
            k = outcomes.count(what)
            lo, hi = wilson_interval(k, n)
            parts.append(f"{what} {100 * k / n:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]")
        print(f"{a.suite} {name}: " + ", ".join(parts))
    cv, orc = runs["mpc-cv"], runs["mpc-cv, true means"]
    went = [s for s, x, y in zip(seeds, cv, orc, strict=True) if x == "collision" and y != "collision"]
    came = [s for s, x, y in zip(seeds, cv, orc, strict=True) if x != "collision" and y == "collision"]
    print(f"collisions of mpc-cv avoided with the true means: {len(went)} {went}; new: {len(came)} {came}")


if __name__ == "__main__":
    main()
