"""Plan among walking people with the library's defaults, as a robot's control loop would.

Two people cross the robot's path; the loop feeds the planner their tracked positions and applies its
command to a unicycle (the planner's own model). Prints the command, the plan's status and the clearance
every second, then where the robot ended up.

    python examples/plan_among_people.py
"""

from __future__ import annotations

import math

from riskmpc import Observation, Planner, PlannerConfig, RobotState, Track

cfg = PlannerConfig()
planner = Planner(cfg)
goal = (8.0, 0.0)
dt = cfg.dt
x, y, heading, v, w = 0.0, 0.0, 0.0, 0.0, 0.0
people = {1: ((4.0, -3.0), (0.0, 0.9)), 2: ((5.5, 3.0), (0.0, -0.8))}  # id: (start, velocity)
history: dict[int, list[tuple[float, float, float]]] = {i: [] for i in people}
closest = math.inf
t = 0.0
reached = False
for k in range(200):
    t = k * dt
    tracks = []
    for i, ((px, py), (vx, vy)) in people.items():
        history[i].append((t, px + vx * t, py + vy * t))
        h = history[i][-10:]
        tracks.append(Track(id=i, times=[s[0] for s in h], positions=[[s[1], s[2]] for s in h], radius=0.3))
        closest = min(closest, math.hypot(h[-1][1] - x, h[-1][2] - y) - 0.3 - cfg.robot_radius)
    result = planner.plan(Observation(time=t, robot=RobotState(x=x, y=y, heading=heading, v=v, w=w), goal=goal,
                                      tracks=tracks))
    if k % round(1.0 / dt) == 0:
        print(f"t={t:4.1f} s  v_cmd={result.control.v:+.2f} m/s  w_cmd={result.control.w:+.2f} rad/s  "
              f"{result.status.value:9s} clearance {closest:.2f} m")
    # the unicycle with first-order actuator lags, eq. (4)
    x, y, heading = x + dt * v * math.cos(heading), y + dt * v * math.sin(heading), heading + dt * w
    v += dt * (result.control.v - v) / cfg.tau_v
    w += dt * (result.control.w - w) / cfg.tau_w
    if math.hypot(goal[0] - x, goal[1] - y) < cfg.robot_radius:  # the robot's disc covers the goal
        reached = True
        break
print(f"{'reached the goal' if reached else 'did not reach the goal'}: stopped at ({x:.2f}, {y:.2f}) after {t:.1f} s, "
      f"{math.hypot(goal[0] - x, goal[1] - y):.3f} m from it; closest surface distance to a person {closest:.3f} m")
