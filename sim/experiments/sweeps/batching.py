"""How many points go into one task: enough that a task's fixed cost is noise, few enough to balance.

A task costs the executor a fixed amount whatever it holds (a Ray task: milliseconds of
scheduling, serialisation and a worker round trip; a process-pool task: a pickle round trip), so
one-point tasks of a few milliseconds would spend most of the sweep on overhead. The batch size
is chosen from an estimate of each point's cost, made from its config alone (so batches, like the
results, do not depend on timing):

    cost(point) = env steps / STEPS_PER_S + POINT_FIXED_S
    env steps   = (training episodes + evaluation episodes) x steps per episode
    steps per episode = (top of the initial battery range - reserve) / consumption / step_s
                         (the longest-lived rUAV, charging neglected: an upper bound within ~5 %)
    a task    = the next points, costliest first, while their summed cost stays within TARGET_TASK_S
                and their number within ceil(points / (TASKS_PER_WORKER x workers)); at least one

so a task runs about a second (``TARGET_TASK_S``: a 10 ms task overhead is then 1 %) and every
worker still gets at least ``TASKS_PER_WORKER`` tasks (the last ones finish close together, and a
lost worker loses at most a quarter of its share). A paper-protocol point (50,000 episodes,
~0.5 s) is one task on its own; a 1,000-episode point (~15 ms) shares its task with ~60 others.
"""

from __future__ import annotations

import math

from sim.experiments.sweeps.spec import LEARNED, Point

STEPS_PER_S = 25e6  # the training kernel on one core (README: 25-30 M steps/s)
POINT_FIXED_S = 0.01  # per point: mission check, engine arrays, the learning-rate table, conditions
TARGET_TASK_S = 1.0
TASKS_PER_WORKER = 4


def steps_per_episode(mission: dict) -> float:
    b = mission["battery"]
    return (b["init_range_wh"][1] - b["reserve_wh"]) * 3600.0 / b["consumption_w"] / mission["step_s"]


def estimated_cost_s(point: Point) -> float:
    c = point.config
    episodes = c["evaluation"]["episodes"] * (c["policy"] != "no-charge")
    if c["policy"] == LEARNED:
        episodes += c["learner"]["episodes"]
    return episodes * steps_per_episode(c["mission"]) / STEPS_PER_S + POINT_FIXED_S


def max_points_per_task(points: list[Point], workers: int) -> int:
    """The balance cap: every worker gets at least TASKS_PER_WORKER tasks."""
    return max(1, math.ceil(len(points) / (TASKS_PER_WORKER * max(1, workers))))


def batches(points: list[Point], workers: int, size: int | None = None) -> list[list[Point]]:
    """Tasks of points. Costliest first (the last tasks to finish are the short ones); each task is
    filled up to TARGET_TASK_S of estimated cost and at most ``max_points_per_task`` points, or, with
    ``size``, exactly ``size`` points (the last one fewer)."""
    order = sorted(points, key=estimated_cost_s, reverse=True)  # stable: equal costs keep the spec's order
    if size is not None:
        return [order[i: i + size] for i in range(0, len(order), size)]
    cap = max_points_per_task(points, workers)
    tasks: list[list[Point]] = []
    task: list[Point] = []
    cost = 0.0
    for p in order:
        c = estimated_cost_s(p)
        if task and (len(task) == cap or cost + c > TARGET_TASK_S):
            tasks.append(task)
            task, cost = [], 0.0
        task.append(p)
        cost += c
    return [*tasks, task] if task else tasks
