"""One definition of an episode: its configuration and its rules, batched over N runs.

The dm_env task (`tasks.py`, a batch of one) and the batched runner (`runner.py`) both play
episodes by these functions, so the two cannot disagree (tested step for step):

* `apply_command` — validate, clip to +-0.30 m/s, multiply by the run's wheel noise;
* `add_scan_noise` — the run's distance noise on the rays that hit;
* `note_goal` and `episode_done` — goal progress and the end of a run;
* `reward`.

Timing (control steps, 0.1 s): at step t the policy sees the scan of pose t and gives command
t. The goal counts as reached at the first step whose pose is within 1 mm / 0.5 deg of it;
from there the run goes on for `steps_after_goal` more commands (the paper's 1 s), so a run
that first sees the goal at step j has j + 1 + steps_after_goal commands; otherwise it ends
after `max_steps` commands (the paper's 20 s), a time limit rather than a terminal state.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from marxbot_mj.episode import tasks
from marxbot_mj.expert import registry as experts
from marxbot_mj.expert.config import ExpertConfig
from marxbot_mj.fields import validate
from marxbot_mj.world import constants as C
from marxbot_mj.world import stations

TASKS = tasks.names()  # the built-in tasks (the registry may hold more: `tasks.names()`)
EXPERTS = experts.names()
DEFAULT_EXPERT = experts.DEFAULT_EXPERT
# Experts whose command at a state depends on what they did before it, which a state
# relabelled by DAgger does not carry (docs/TRAINING.md): the reason why.
MEMORY_EXPERTS = experts.memory_experts()


def expert_config(name: str, task: str) -> ExpertConfig:
    """The parameters of the expert called `name` (`expert.registry`, docs/EXPERT.md) on the
    task called `task`: the paper's law and 'clearance' use the reverse gear only where the
    task's goal is the docking pose (Task 1), as the paper did."""
    return experts.get(name).config(docking=tasks.get(task).docking)


@dataclass(frozen=True)
class EpisodeConfig:
    """What happens in an episode. Defaults are the paper's, except where marked ours."""

    task: str = field(
        default="fixed_goal",
        metadata={
            "help": "fixed_goal: dock at the station (Task 1); ring_goal: reach a goal "
            "drawn in the ring around it (Task 2)",
            "choices": tasks.names,
        },
    )
    station: str = field(
        default="mono",
        metadata={
            "help": "the station's colouring: one colour, or red/green/yellow parts",
            "choices": stations.names,
        },
    )
    max_steps: int = field(
        default=C.EPISODE_STEPS,
        metadata={"help": "control steps of 0.1 s before a run ends", "low": 1},
    )
    steps_after_goal: int = field(
        default=C.STEPS_AFTER_GOAL,
        metadata={"help": "commands given after the step at which the goal is reached", "low": 0},
    )
    wheel_noise: float = field(
        default=0.0,
        metadata={
            "help": "multiplicative uniform noise on each wheel command, e.g. 0.02 (Enki's +-2 %)",
            "low": 0,
            "below": 1,
            "what": "a number",
        },
    )
    scan_noise: float = field(
        default=0.0,
        metadata={
            "help": "standard deviation (m) of Gaussian noise on the distance of each ray "
            "that hits",
            "low": 0,
            "below": 1,
            "what": "a standard deviation (m)",
        },
    )
    colour_range: float = field(
        default=math.inf,
        metadata={"help": "distance (m) within which the scanner reports the colour of what it "
                  "hits; beyond its 1.5 m range a hit reads 1.5 m with its colour, as the "
                  "paper's Enki scanner did (inf, the default: measured better for learning "
                  "than a blank scan and a search; docs/EXPERT.md); 1.5: nothing beyond",
                  "low": C.SCAN_RANGE, "finite": False,
                  "what": "a distance (m; inf: any)"},
    )  # fmt: skip
    expert: str = field(
        default=DEFAULT_EXPERT,
        metadata={
            "help": "the omniscient expert: the paper's law, ours that detours round the "
            "station (Task 1), or ours that plans round it, stops at the goal and searches on "
            "a blank scan ('smooth'); without the back-off ('steady'); or 'smooth' planning "
            "afresh every step ('replanning', for learners on Task 2), that without the "
            "back-off and barely steering to the goal's axis near it ('aligning', for a "
            "learner's control head): docs/EXPERT.md",
            "choices": experts.names,
        },
    )

    def __post_init__(self) -> None:
        validate(self)

    @property
    def expert_config(self) -> ExpertConfig:
        return expert_config(self.expert, self.task)

    def expert_parameters(self) -> dict[str, Any]:
        """The expert's gains and limits as a dataset records them (JSON types: tuples as
        lists), so that a stored record compares equal to a fresh one."""
        return json.loads(json.dumps(asdict(self.expert_config)))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# --- per-run random streams: the same for a run whichever way it is played --------------------


def wheel_noise_seed(seed: int, run: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([seed, run, 1])


def scan_noise_seed(seed: int, run: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([seed, run, 2])


def noise_generators(
    config: EpisodeConfig, seed: int, run: int
) -> tuple[np.random.Generator | None, np.random.Generator | None]:
    """The run's wheel-noise and scan-noise generators (None where that noise is off)."""
    wheel = np.random.default_rng(wheel_noise_seed(seed, run)) if config.wheel_noise else None
    scan = np.random.default_rng(scan_noise_seed(seed, run)) if config.scan_noise else None
    return wheel, scan


# --- the rules, batched over N runs ------------------------------------------------------------


def apply_command(
    command: np.ndarray,
    config: EpisodeConfig,
    rows: np.ndarray,
    wheel_rngs: list[np.random.Generator | None],
    *,
    what: str = "the policy's command",
) -> np.ndarray:
    """(N, 2) wheel speeds actually sent to the motors, from the commands of N runs, of which
    `rows` are running: refused unless finite there, clipped to +-0.30 m/s, then each running
    row multiplied by (1 + U(-1, 1) * wheel_noise) drawn from its own generator."""
    command = np.asarray(command, np.float64)
    n = len(wheel_rngs)
    if command.shape != (n, 2):
        raise ValueError(
            f"{what} must be wheel speeds of shape ({n}, 2) (left, right in m/s for each of "
            f"{n} runs), got shape {command.shape}"
        )
    bad = [i for i in rows if not np.all(np.isfinite(command[i]))]
    if bad:
        raise ValueError(
            f"{what} must be finite wheel speeds (left, right in m/s): run slot {bad[0]} gave "
            f"{command[bad[0]].tolist()}"
        )
    command = np.clip(command, -C.MAX_WHEEL_SPEED, C.MAX_WHEEL_SPEED)
    if not config.wheel_noise:
        return command
    applied = command.copy()
    for i in rows:
        applied[i] *= 1 + wheel_rngs[i].uniform(-1, 1, 2) * config.wheel_noise
    return applied


def add_scan_noise(
    distance: np.ndarray,
    config: EpisodeConfig,
    rows: np.ndarray,
    scan_rngs: list[np.random.Generator | None],
) -> np.ndarray:
    """Distances (N, 180) with the run's Gaussian noise on the rays that hit, kept within
    [0, range]; misses stay at the range. A fixed 180 draws per step, hit or not, so a run's
    stream does not depend on what it saw."""
    if not config.scan_noise:
        return distance
    noisy = distance.copy()
    for i in rows:
        draw = scan_rngs[i].normal(0.0, config.scan_noise, C.SCAN_RAYS).astype(np.float32)
        hit = distance[i] < C.SCAN_RANGE
        noisy[i, hit] = np.clip(distance[i, hit] + draw[hit], 0.0, C.SCAN_RANGE)
    return noisy


def note_goal(
    first_reached: np.ndarray, t: np.ndarray, reached: np.ndarray, active: np.ndarray
) -> None:
    """Record, in place, step t as the first at the goal for running runs that reach it now."""
    newly = reached & (first_reached < 0) & active
    first_reached[newly] = t[newly]


def episode_done(
    first_reached: np.ndarray, t: np.ndarray, config: EpisodeConfig, active: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(done, at_goal), (N,) each, after t commands: runs whose goal was reached
    `steps_after_goal` commands ago (a terminal state), or that used up `max_steps`."""
    at_goal = (first_reached >= 0) & (t - 1 - first_reached >= config.steps_after_goal)
    return active & (at_goal | (t >= config.max_steps)), active & at_goal


def reward(position_error: np.ndarray, heading_error: np.ndarray) -> np.ndarray:
    """In [0, 1]: 1 at the goal, falling with distance (10 cm scale) and heading error."""
    return np.exp(-np.asarray(position_error) / 0.1) * (1 + np.cos(heading_error)) / 2


def goal_observation(goal_pose: np.ndarray) -> np.ndarray:
    """(..., 4) float32 (x, y, cos yaw, sin yaw): no wrap-around jump, unlike the raw yaw."""
    goal_pose = np.asarray(goal_pose)
    yaw = goal_pose[..., 2]
    return np.stack(
        [goal_pose[..., 0], goal_pose[..., 1], np.cos(yaw), np.sin(yaw)], axis=-1
    ).astype(np.float32)


__all__ = [
    "TASKS",
    "EXPERTS",
    "DEFAULT_EXPERT",
    "EpisodeConfig",
    "expert_config",
    "noise_generators",
    "apply_command",
    "add_scan_noise",
    "note_goal",
    "episode_done",
    "reward",
    "goal_observation",
]
