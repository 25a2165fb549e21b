"""The runs of a dataset: the episode they play, how many, from which seed, where each starts and
what it aims for (goals, start-pose distributions and the paper's demo sets).

Run i of a seed draws its goal and start from its own stream, `SeedSequence(seed).spawn(...)[i]`,
so run i is the same whether it is episode i of a dm_env task, row i of a dataset, or a run of
another dataset of the same seed with more runs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from marxbot_mj.episode import tasks
from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.fields import validate
from marxbot_mj.world import constants as C
from marxbot_mj.world.geometry import wrap_angle
from marxbot_mj.world.stations import BOXES, check_poses, station_distance

INITIAL_POSES = ("uniform", "near-goal", "demo-circle", "demo-various")
# 'near-goal' starts (ours): where a learned controller ends up when it misses the strict
# tolerance, a few mm to cm off the goal, its heading a few degrees off the goal's.

# The paper's demo starts relative to the goal: (r, bearing from the goal, absolute heading).
_DEMO_CIRCLE = [(2.0, k * 2 * math.pi / 10, k * 2 * math.pi / 10 - math.pi / 2) for k in range(10)]
_G = C.FIXED_GOAL[0]
# The first demo-various start, the station's centre facing out, overlaps the back wall by
# 1.5 cm: ours starts 2.5 cm further out, clear of it by 1 cm as every other start is.
_CENTRE = _G - (BOXES[2, 1] + C.ROBOT_RADIUS + C.STATION_CLEARANCE)  # back wall's face + 9.5 cm
_DEMO_VARIOUS = list(
    zip(
        (_CENTRE, _G, 2 * _G, 2 * _G, 2 * _G, 2.0, 2.0),
        (math.pi, -math.pi / 12, 3 * math.pi / 4, math.pi, 5 * math.pi / 4, -math.pi / 4,
         7 * math.pi / 8),
        (0.0, math.pi / 2, 5 * math.pi / 4, 0.0, math.pi / 2, -math.pi / 6, -math.pi / 6),
        strict=True,
    )
)  # fmt: skip
DEMO_POSES = {"demo-circle": _DEMO_CIRCLE, "demo-various": _DEMO_VARIOUS}


def sample_goal(task: str, random: np.random.RandomState) -> np.ndarray:
    """(3,) goal pose of a run of the task called `task` (`episode.tasks`)."""
    return tasks.get(task).sample_goal(random)


def clearance(xy: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """m from `xy` to the station and, if it is scaled, to the scaled one too (the nearer): a
    start clear of both is a start of the reference station's runs that also clears the
    variant's."""
    distance = station_distance(xy)
    if scale == 1:
        return distance
    return np.minimum(distance, scale * station_distance(np.asarray(xy) / scale))


def _clear_pose(
    goal: np.ndarray,
    random: np.random.RandomState,
    radius: float,
    heading: Callable[[np.random.RandomState], float],
    scale: float = 1.0,
) -> np.ndarray:
    """(3,) pose uniform over the disc of `radius` round the goal, its heading drawn by
    `heading`, clear of the station (scaled by `scale`) by 1 cm (drawn again until it is)."""
    while True:
        r = radius * math.sqrt(random.uniform())
        bearing = random.uniform(0.0, 2 * math.pi)
        xy = goal[:2] + r * np.array([math.cos(bearing), math.sin(bearing)])
        yaw = heading(random)
        if clearance(xy, scale) >= C.ROBOT_RADIUS + C.STATION_CLEARANCE:
            return np.array([xy[0], xy[1], float(wrap_angle(yaw))])


def sample_initial_pose(
    goal: np.ndarray,
    random: np.random.RandomState,
    radius: float = C.INITIAL_RADIUS,
    scale: float = 1.0,
) -> np.ndarray:
    """(3,) pose uniform over the disc of `radius` (the paper's 1.8 m) around the goal, heading
    uniform, clear of the station by 1 cm (the original did not reject overlaps; we do)."""
    return _clear_pose(goal, random, radius, lambda r: r.uniform(0.0, 2 * math.pi), scale)


def sample_near_goal_pose(
    goal: np.ndarray, random: np.random.RandomState, scale: float = 1.0
) -> np.ndarray:
    """(3,) pose uniform over the C.NEAR_GOAL_START_RADIUS disc round the goal, heading within
    C.NEAR_GOAL_START_HEADING of the goal's, clear of the station by 1 cm."""

    def heading(r: np.random.RandomState) -> float:
        return goal[2] + r.uniform(-C.NEAR_GOAL_START_HEADING, C.NEAR_GOAL_START_HEADING)

    return _clear_pose(goal, random, C.NEAR_GOAL_START_RADIUS, heading, scale)


def check_initial_poses(initial_poses: str, runs: int) -> None:
    if initial_poses not in INITIAL_POSES:
        raise ValueError(
            f"unknown initial poses {initial_poses!r}: choose one of {', '.join(INITIAL_POSES)}"
        )
    if initial_poses in DEMO_POSES and runs != len(DEMO_POSES[initial_poses]):
        count = len(DEMO_POSES[initial_poses])
        raise ValueError(f"{initial_poses} has {count} poses: pass --runs {count}")


def run_seed(seed: int, run: int) -> np.random.SeedSequence:
    """Run `run`'s stream: the same as `SeedSequence(seed).spawn(n)[run]` for any n > run."""
    return np.random.SeedSequence(seed, spawn_key=(run,))


def check_goal(task: str, goal: Sequence[float]) -> np.ndarray:
    """`goal` (x, y, yaw) as an array if the task called `task` can aim at it, else a
    ValueError saying why (the task's own check: `Task.check_goal`)."""
    return tasks.get(task).check_goal(goal)


def draw_run(
    task: str,
    initial_poses: str,
    seed: int,
    run: int,
    goal: Sequence[float] | None = None,
    radius: float = C.INITIAL_RADIUS,
    station_scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The start pose and goal pose, (3,) each, of run `run` of a seed; `goal` (checked by
    `check_goal`) in place of the drawn one; uniform starts within `radius` of the goal, clear
    of the station scaled by `station_scale` as well as of the reference one (and the drawn
    goal that of the scaled station: `Task.scaled_goal`)."""
    random = np.random.RandomState(np.random.MT19937(run_seed(seed, run)))
    if goal is None:
        goal = sample_goal(task, random)
        if station_scale != 1:  # the task's goal at the scaled station (Task 1's moves with it)
            goal = tasks.get(task).scaled_goal(goal, station_scale)
    else:
        goal = check_goal(task, goal)
    if initial_poses == "uniform":
        initial = sample_initial_pose(goal, random, radius, station_scale)
    elif initial_poses == "near-goal":
        initial = sample_near_goal_pose(goal, random, station_scale)
    else:
        initial = demo_pose(goal, *DEMO_POSES[initial_poses][run], station_scale)
    initial[2] = wrap_angle(initial[2])
    return initial, goal


def demo_pose(
    goal: np.ndarray, r: float, bearing: float, heading: float, scale: float = 1.0
) -> np.ndarray:
    """(3,) the demo start at `r`, `bearing` from `goal`. A start that would overlap the station
    (a Task 2 goal lies anywhere in the ring, so a start set relative to it can fall on the
    station) is moved out along its bearing, 1 cm at a time, until clear by 1 cm (ours)."""
    direction = np.array([math.cos(bearing), math.sin(bearing)])
    while clearance(goal[:2] + r * direction, scale) < C.ROBOT_RADIUS + C.STATION_CLEARANCE - 1e-9:
        r += 0.01
    x, y = goal[:2] + r * direction
    return np.array([x, y, heading])


def check_run_set(config: GenerateConfig) -> None:
    """Draw every start and goal of `config` and refuse one the runner would refuse, before
    anything is simulated (a command runs all its run sets' checks first)."""
    episode = config.episode
    initial, goals = draw_runs(
        episode.task, config.initial_poses, config.seed, config.runs, config.goal,
        episode.start_radius, episode.station_scale,
    )  # fmt: skip
    check_poses(initial, name=f"{config.initial_poses} start")


def draw_runs(
    task: str,
    initial_poses: str,
    seed: int,
    runs: int,
    goal: Sequence[float] | None = None,
    radius: float = C.INITIAL_RADIUS,
    station_scale: float = 1.0,
) -> tuple[np.ndarray, ...]:
    """Start and goal poses (runs, 3) each of runs 0 .. runs - 1 (all aiming at `goal` if
    given; uniform starts within `radius`, clear of the station scaled by `station_scale`)."""
    check_initial_poses(initial_poses, runs)
    pairs = [
        draw_run(task, initial_poses, seed, i, goal, radius, station_scale) for i in range(runs)
    ]
    return np.array([p[0] for p in pairs]).reshape(runs, 3), np.array(
        [p[1] for p in pairs]
    ).reshape(runs, 3)


def run_ids(seed: int, runs: int) -> np.ndarray:
    """(runs,) uint64: the first word of each run's stream, stored with a dataset's runs."""
    return np.array([run_seed(seed, i).generate_state(1, np.uint64)[0] for i in range(runs)])


DEFAULT_RUNS = 2000  # paper


@dataclass(frozen=True)
class GenerateConfig:
    """A dataset of runs: the episode they play, how many, from which starts, with which seed."""

    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    runs: int | None = field(
        default=None,
        metadata={"help": f"runs to simulate; default {DEFAULT_RUNS} (the paper's), or the "
                  "size of a demo set", "low": 1, "what": "a positive integer"},
    )  # fmt: skip
    seed: int = field(
        default=0,
        metadata={"help": "one seed for the whole dataset: it is reproduced bit for bit",
                  "low": 0, "what": "a non-negative integer"},
    )  # fmt: skip
    initial_poses: str = field(
        default="uniform",
        metadata={"help": "uniform over the 1.8 m disc round the goal; near-goal: within 6 cm "
                  "of it, heading within 30 degrees of its (ours: where learners miss); or one "
                  "of the paper's demo sets", "choices": INITIAL_POSES,
                  "what": "initial poses"},
    )  # fmt: skip
    goal: tuple[float, float, float] | None = field(
        default=None,
        metadata={"help": "aim every run at this goal X Y YAW (m, m, rad), which must lie in "
                  "Task 2's ring; default: a goal drawn per run"},
    )  # fmt: skip

    def __post_init__(self) -> None:
        if not isinstance(self.episode, EpisodeConfig):
            raise ValueError(f"episode must be an EpisodeConfig, got {self.episode!r}")
        if self.runs is None:
            runs = len(DEMO_POSES.get(self.initial_poses, ())) or DEFAULT_RUNS
            object.__setattr__(self, "runs", runs)
        validate(self)
        check_initial_poses(self.initial_poses, self.runs)
        if self.goal is not None:
            object.__setattr__(self, "goal", tuple(check_goal(self.episode.task, self.goal)))

    def to_dict(self) -> dict[str, Any]:
        """Flat, as stored in a dataset's attributes: the episode's fields, then the run set's."""
        out = {**self.episode.to_dict(), "runs": self.runs, "seed": self.seed,
               "initial_poses": self.initial_poses}  # fmt: skip
        return out if self.goal is None else {**out, "goal": list(self.goal)}

    @classmethod
    def for_demo(cls, initial_poses: str, **kwargs: Any) -> GenerateConfig:
        return cls(initial_poses=initial_poses, runs=len(DEMO_POSES[initial_poses]), **kwargs)
