"""The navigation benchmark: pilots drive routes through towns, CARLA CoRL2017-style.

Each pilot drives the routes of each task (straight, one turn, navigation, and navigation with obstacles:
a navigation route with one of today's named scenarios placed along it) in each town under the
evaluator's rule (> 1 m from the lane center, off road, collision, stall; re-centred; 6 s each; with
obstacles the lane rule is the scenarios' 4 m, so that a pass through the other lane is no intervention).
A route is a *success* when the car reaches its goal with no intervention (CoRL2017's success;
a timeout is a failure). Beside it: route completion, wrong turns (junctions left by another lane
than the route's: the route is planned again from there, so a wrong turn costs time, not the route),
interventions per km and a driving score — route completion × ``INTERVENTION_PENALTY`` per
intervention, CARLA's product form over the one infraction this benchmark counts.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drivelab.driving.backends import Backend, backend_for, run_episodes
from drivelab.driving.episodes import Episode
from drivelab.driving.evaluate import pilot_recipes
from drivelab.driving.interventions import InterventionRule
from drivelab.driving.loop import DriveResult
from drivelab.driving.pilots import PilotSpec
from drivelab.driving.results import unique_names
from drivelab.sim.route import TASKS as ROUTE_TASKS
from drivelab.sim.simulator import SimConfig, load_world
from drivelab.sim.track import is_heldout_seed
from drivelab.types import Pilot

INTERVENTION_PENALTY = 0.7  #: a driving score's factor per intervention (CARLA's for running a red light)
#: the benchmark's tasks: the route tasks, and CoRL2017's fourth column with obstacles on a navigation route
TASKS: tuple[str, ...] = (*ROUTE_TASKS, "obstacles")
#: the named scenarios of the obstacles column (a blocked road has no way through to the goal; a blocked lane is
#: longer than a block)
ROUTE_SCENARIOS: tuple[str, ...] = ("lane_box", "lane_cones", "stopped_car", "shoulder", "slow_vehicle")
#: the lane rule with obstacles: a pass through the other lane (its center is 3.7 m away) is no intervention
OBSTACLE_OFFSET_M = 4.0
_TASK_COLORS = {"straight": "tab:blue", "one_turn": "tab:orange", "navigation": "tab:green", "obstacles": "tab:purple"}


@dataclass
class RouteDrive:
    """One route driven: its town, route seed and task, and the drive."""

    town: int
    route: int
    task: str
    drive: DriveResult

    @property
    def driving_score(self) -> float:
        return 100.0 * self.drive.route_completion * INTERVENTION_PENALTY**self.drive.interventions

    def summary(self) -> dict[str, object]:
        return {"town": self.town, "route": self.route, "task": self.task, "driving_score": self.driving_score, **self.drive.summary()}


@dataclass
class NavigationEvaluation:
    pilot: str
    drives: list[RouteDrive]

    def figures(self, task: str | None = None, heldout: bool | None = None) -> dict[str, float]:
        """Success %, route completion %, wrong turns, interventions per km and driving score over the drives of one
        task (None: all) in held-out or training towns (None: both)."""
        d = [x for x in self.drives if (task is None or x.task == task) and (heldout is None or is_heldout_seed(x.town) == heldout)]
        km = sum(x.drive.route_done_m for x in d) / 1000.0
        return {
            "routes": len(d),
            "success_pct": 100.0 * float(np.mean([x.drive.success for x in d])) if d else 0.0,
            "route_completion_pct": 100.0 * float(np.mean([x.drive.route_completion for x in d])) if d else 0.0,
            "wrong_turns": sum(x.drive.wrong_turns for x in d),
            "interventions": sum(x.drive.interventions for x in d),
            "interventions_per_km": sum(x.drive.interventions for x in d) / km if km > 0 else 0.0,
            "driving_score": float(np.mean([x.driving_score for x in d])) if d else 0.0,
            "km": km,
        }

    def to_json(self) -> dict:
        tasks = sorted({x.task for x in self.drives}, key=TASKS.index)
        by = {
            f"{t} {'held-out' if h else 'training'}": self.figures(t, h)
            for h in (False, True)
            for t in tasks
            if any(x.task == t and is_heldout_seed(x.town) == h for x in self.drives)
        }
        return {"pilot": self.pilot, "overall": self.figures(), "by_task": by, "per_route": [x.summary() for x in self.drives]}


def evaluate_routes(
    specs: Sequence[PilotSpec | Pilot],
    towns: Sequence[int],
    routes: Sequence[int],
    tasks: Sequence[str] = TASKS,
    sim_config: SimConfig | None = None,
    rule: InterventionRule | None = None,
    max_seconds: float | None = None,
    backend: Backend | None = None,
    jobs: int = 1,
    progress: bool = True,
) -> list[NavigationEvaluation]:
    """Every pilot on the route of every route seed of every task in every town, under the same ``rule``."""
    for t in tasks:
        if t not in TASKS:
            raise ValueError(f"unknown navigation task {t!r}; the tasks are {', '.join(TASKS)}")
    rule = rule or InterventionRule()
    backend = backend or backend_for(jobs)
    names = unique_names(specs)
    recipes = pilot_recipes(specs, backend)
    keys = [(town, route, task) for town in towns for task in tasks for route in routes]
    episodes = [
        _episode(r, n, town, route, task, sim_config, rule, max_seconds)
        for town, route, task in keys
        for r, n in zip(recipes, names, strict=True)
    ]
    done = run_episodes(episodes, backend, progress=progress, desc="routes")
    k = len(specs)
    return [NavigationEvaluation(n, [RouteDrive(*key, done[j * k + i].drive) for j, key in enumerate(keys)]) for i, n in enumerate(names)]


def _episode(recipe, name: str, town: int, route: int, task: str, sim_config, rule: InterventionRule, max_seconds) -> Episode:  # noqa: ANN001
    if task != "obstacles":
        return Episode(recipe, town, name, sim_config, max_seconds=max_seconds, rule=rule, route=route, task=task)
    scenario = ROUTE_SCENARIOS[route % len(ROUTE_SCENARIOS)]  # each scenario in turn over consecutive route seeds
    rule = dataclasses.replace(rule, offset_m=max(rule.offset_m, OBSTACLE_OFFSET_M))
    return Episode(
        recipe,
        town,
        name,
        sim_config,
        max_seconds=max_seconds,
        rule=rule,
        scenario=scenario,
        scenario_seed=route,
        route=route,
        task="navigation",
    )


def navigation_table(evals: list[NavigationEvaluation]) -> str:
    """CoRL2017's table: success per task, in training and held-out towns, every pilot side by side, with the other
    figures beside it."""
    width = max([12] + [len(e.pilot) for e in evals])
    head = (
        f"{'towns':>9s} {'task':>11s} {'pilot':>{width}s} {'routes':>6s} {'success %':>9s} {'completion %':>12s} "
        f"{'wrong turns':>11s} {'interv./km':>10s} {'DS':>6s}"
    )
    lines = [head, "-" * len(head)]
    tasks = sorted({x.task for e in evals for x in e.drives}, key=TASKS.index)
    for heldout in (False, True):
        for task in tasks:
            for e in evals:
                f = e.figures(task, heldout)
                if not f["routes"]:
                    continue
                lines.append(
                    f"{'held-out' if heldout else 'training':>9s} {task:>11s} {e.pilot:>{width}s} {f['routes']:6d} {f['success_pct']:9.1f} "
                    f"{f['route_completion_pct']:12.1f} {f['wrong_turns']:11d} {f['interventions_per_km']:10.2f} {f['driving_score']:6.1f}"
                )
    return "\n".join(lines)


def plot_routes(evals: list[NavigationEvaluation], path: str | os.PathLike[str], sim_config: SimConfig | None = None) -> None:
    """The first pilot's routes on each town's map: the roads in grey, each route driven in its task's colour (a failed
    one in red, a star where it ended, a cross per intervention)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = sim_config or SimConfig()
    main = evals[0]
    towns = sorted({x.town for x in main.drives})
    cols = min(len(towns), 3)
    rows = -(-len(towns) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 5.4 * rows), layout="constrained", squeeze=False)
    for ax in axes.flat[len(towns) :]:
        ax.axis("off")
    for ax, town_seed in zip(axes.flat, towns, strict=False):
        town = load_world(town_seed, cfg.town, cfg.world).town
        assert town is not None
        for road in town.roads.values():
            c = road.centerline
            for off in (-c.road_half_width_m, c.road_half_width_m):
                edge = c.point_at(np.append(c.s_m, c.length_m), off)
                ax.plot(edge[:, 0], edge[:, 1], color="0.6", lw=0.6)
        for j in town.junctions.values():
            ax.fill(j.polygon[:, 0], j.polygon[:, 1], color="0.85", lw=0)
        drives = [x for x in main.drives if x.town == town_seed]
        for x in drives:
            xy, failed = x.drive.trajectory_xy, not x.drive.success
            if len(xy) > 1:
                color = "tab:red" if failed else _TASK_COLORS[x.task]
                ax.plot(
                    xy[:, 0], xy[:, 1], color=color, lw=2.0 if failed else 1.1, alpha=0.9 if failed else 0.55, zorder=3 if failed else 2
                )
                ax.plot(xy[-1, 0], xy[-1, 1], "*", color=color, ms=7, zorder=4)
            if x.drive.intervention_xy:
                p = np.array(x.drive.intervention_xy)
                ax.plot(p[:, 0], p[:, 1], "x", color="black", ms=7, mew=2, zorder=5)
        ok = sum(x.drive.success for x in drives)
        ax.set_aspect("equal")
        ax.set_title(
            f"town {town_seed} ({'held-out' if is_heldout_seed(town_seed) else 'training'}): {main.pilot}, {ok}/{len(drives)} routes",
            fontsize=9,
        )
    handles = [plt.Line2D([], [], color=c, lw=2, label=t) for t, c in _TASK_COLORS.items()]
    handles += [
        plt.Line2D([], [], color="tab:red", lw=2, label="failed"),
        plt.Line2D([], [], color="0.3", marker="*", lw=0, label="goal"),
        plt.Line2D([], [], color="black", marker="x", lw=0, mew=2, label="intervention"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8)
    fig.savefig(path, dpi=100)
    plt.close(fig)
