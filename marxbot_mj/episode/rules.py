"""One definition of an episode: its configuration and its rules, batched over N runs.

The dm_env task (`tasks.py`, a batch of one) and the batched runner (`runner.py`) both play
episodes by these functions, so the two cannot disagree (tested step for step):

* `apply_command` — validate, clip to +-0.30 m/s, delay (lag), the run's wheel gains and noise;
* `see_variants` — the run's station palette and distractors on the station's scan
  (`variants.py`);
* `perturb_scans` — the run's scanner perturbations (`perturbations.py`);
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
from marxbot_mj.episode import variants as V
from marxbot_mj.episode.perturbations import (
    ALWAYS_RECORDED,
    PERTURBATION_FIELDS,
    CommandQueue,
    Perturbations,
    RunNoise,
    perturb_command,
    perturb_scan,
    scans_are_perturbed,
)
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
class EpisodeConfig(Perturbations):
    """What happens in an episode. Defaults are the paper's, except where marked ours; the
    perturbations (`perturbations.py`) are its options too, all off by default."""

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

    substeps: int = field(
        default=C.SUBSTEPS,
        metadata={"help": "physics steps per 0.1 s control step (the timestep is 0.1 s over "
                  "it); every published figure is at the default (docs/SUBSTEPS.md)",
                  "low": 1, "what": "a positive integer"},
    )  # fmt: skip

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
        """As datasets and checkpoints record it: the perturbations that are on (and the two
        noises every record has carried), in the order records always had."""
        values = asdict(self)
        order = ("task", "station", "max_steps", "steps_after_goal", *ALWAYS_RECORDED,
                 "colour_range", "expert")  # fmt: skip
        recorded = {k: values[k] for k in order}
        if self.substeps != C.SUBSTEPS:  # recorded only where it is not what records always had
            recorded["substeps"] = self.substeps
        return {**recorded, **{k: v for k, v in self.perturbed().items() if k not in recorded}}

    @property
    def variant(self) -> V.W.Variant:
        """What its model is compiled from besides the station: the scale, the distractors."""
        return V.variant(self)

    @property
    def perturbations(self) -> Perturbations:
        return Perturbations(**{k: getattr(self, k) for k in PERTURBATION_FIELDS})


# --- per-run random streams: the same for a run whichever way it is played --------------------


def run_noise(
    config: EpisodeConfig,
    seed: int,
    run: int,
    start: np.ndarray | None = None,
    goal: np.ndarray | None = None,
) -> RunNoise:
    """The run's perturbation generators and per-run draws (`perturbations.RunNoise`), with its
    palette and, given its start and goal, its distractors (`variants`)."""
    noise = RunNoise(config, seed, run)
    noise.palette = V.run_palette(config.station, config.station_palette, seed, run)
    if start is not None and config.distractors:
        noise.layout = V.place(config, seed, run, start, goal, noise.palette)
    return noise


def see_variants(
    distance: np.ndarray,
    colour: np.ndarray,
    poses: np.ndarray,
    rows: np.ndarray,
    config: EpisodeConfig,
    noises: list[RunNoise | None],
) -> tuple[np.ndarray, np.ndarray]:
    """Scans of the station alone from `poses` as the rows' worlds show them: the station
    repainted by each run's palette, its distractors merged in (`variants.see`)."""
    return V.see(distance, colour, poses, rows, config, noises)


# --- the rules, batched over N runs ------------------------------------------------------------


def apply_command(
    command: np.ndarray,
    config: EpisodeConfig,
    rows: np.ndarray,
    noises: list[RunNoise | None],
    *,
    queue: CommandQueue | None = None,
    what: str = "the policy's command",
) -> np.ndarray:
    """(N, 2) wheel speeds actually sent to the motors, from the commands of N runs, of which
    `rows` are running: refused unless finite there, clipped to +-0.30 m/s, delayed by `queue`
    (the lag), then each running row through its run's wheel gains and noise."""
    command = np.asarray(command, np.float64)
    n = len(noises)
    if command.shape != (n, 2):
        raise ValueError(
            f"{what} must be wheel speeds of shape ({n}, 2) (left, right in m/s for each of "
            f"{n} runs), got shape {command.shape}"
        )
    rows_at = np.asarray(rows, dtype=np.int64)
    bad = rows_at[~np.isfinite(command[rows_at]).all(axis=1)]  # one pass, not one per row
    if len(bad):
        raise ValueError(
            f"{what} must be finite wheel speeds (left, right in m/s): run slot {bad[0]} gave "
            f"{command[bad[0]].tolist()}"
        )
    command = np.clip(command, -C.MAX_WHEEL_SPEED, C.MAX_WHEEL_SPEED)
    if queue is not None:
        command = queue.push(command, rows)
    if not (config.wheel_noise or config.wheel_bias):
        return command
    applied = command.copy()
    for i in rows:
        applied[i] = perturb_command(command[i], noises[i])
    return applied


def command_queue(config: EpisodeConfig, n: int) -> CommandQueue | None:
    """The lag's queue for N slots, or None without lag."""
    return CommandQueue(n, config.lag_steps) if config.lag_steps else None


def perturb_scans(
    distance: np.ndarray,
    colour: np.ndarray,
    config: EpisodeConfig,
    rows: np.ndarray,
    noises: list[RunNoise | None],
) -> tuple[np.ndarray, np.ndarray]:
    """Scans (N, 180) and (N, 180, 3) as the perturbed scanner reports them on the running
    `rows` (`perturbations.perturb_scan`); unperturbed, the same arrays."""
    if not scans_are_perturbed(config):
        return distance, colour
    distance, colour = distance.copy(), colour.copy()
    for i in rows:
        distance[i], colour[i] = perturb_scan(distance[i], colour[i], noises[i])
    return distance, colour


def scan_poses(
    poses: np.ndarray, rows: np.ndarray, config: EpisodeConfig, noises: list[RunNoise | None]
) -> np.ndarray:
    """The poses the scans are cast from: the robot's, yawed by each run's scanner mount."""
    if not config.mount_yaw:
        return poses  # the usual case: no loop over the slots on every step
    offsets = [noises[i].mount_yaw if noises[i] is not None else 0.0 for i in rows]
    if not any(offsets):
        return poses
    poses = poses.copy()
    poses[rows, 2] += offsets
    return poses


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
    "run_noise",
    "see_variants",
    "apply_command",
    "command_queue",
    "perturb_scans",
    "scan_poses",
    "note_goal",
    "episode_done",
    "reward",
    "goal_observation",
]
