"""User planners (``riskmpc bench --planners tests.dying_planner:Dies``) whose worker process dies in the middle
of an episode, as a process killed by the system (out of memory) or crashing in C code does: ``os._exit``, no
exception, no clean-up. ``Dies`` dies in every episode (a line per death in $RISKMPC_TEST_DEATHS, if set);
``DiesOnce`` only in the first episode after $RISKMPC_TEST_DIE_ONCE (a path) names a file that does not exist
yet (it creates it, then dies)."""

from __future__ import annotations

import os

from riskmpc.config import PlannerConfig
from riskmpc.planning.dwa import DWAPlanner
from riskmpc.types import Observation, PlanResult


class Dies(DWAPlanner):
    def plan(self, obs: Observation) -> PlanResult:
        deaths = os.environ.get("RISKMPC_TEST_DEATHS")
        if deaths:  # one line per death
            with open(deaths, "a") as fh:
                fh.write(f"{os.getpid()}\n")
        os._exit(70)


class DiesOnce(DWAPlanner):
    def __init__(self, cfg: PlannerConfig) -> None:
        super().__init__(cfg)
        self.marker = os.environ["RISKMPC_TEST_DIE_ONCE"]

    def plan(self, obs: Observation) -> PlanResult:
        try:
            os.close(os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            return super().plan(obs)
        os._exit(70)
