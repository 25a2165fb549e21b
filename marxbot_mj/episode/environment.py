"""dm_control tasks: drive the marXbot to a pose relative to the docking station.

`load(task, station=..., seed=...)` returns a dm_env Environment. Observations:

* ``scan_distance`` (180,) float32, m; ``scan_colour`` (180, 3) uint8, RGB (see scanner.py)
* ``goal`` (4,) float32: goal (x, y, cos yaw, sin yaw) in the station frame
* ``privileged_robot_pose`` (3,) float64: the true (x, y, yaw), for the expert and for metrics

The action is (left, right) rim speed in m/s, bounded to +-0.30. The episode is the one of
`episode.py` played as a batch of one: episode k of seed S is run k of a dataset of seed S (same
start, goal, noise, expert labels and end), tested against the batched runner step for step.
"""

from __future__ import annotations

import collections
from dataclasses import replace

import numpy as np
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from marxbot_mj.episode import rules as E
from marxbot_mj.episode import tasks
from marxbot_mj.episode import variants as V
from marxbot_mj.episode.runs import check_goal, draw_run
from marxbot_mj.expert.law import Expert
from marxbot_mj.world import constants as C
from marxbot_mj.world import variants as W
from marxbot_mj.world.geometry import goal_reached, pose_errors
from marxbot_mj.world.physics import Physics
from marxbot_mj.world.scanner import sees_station

TASKS = E.TASKS
_ONE = np.array([0])  # the only row of a batch of one
_ALL = np.array([True])


def goal_bound() -> float:
    """|x|, |y| of every goal of every task (one bound for all, so that a policy's observation
    space is the same on any task), rounded up to float32 as the goal observation is stored."""
    return float(np.nextafter(np.float32(tasks.goal_bound()), np.inf))


def pose_bound(config: E.EpisodeConfig) -> float:
    """|x|, |y| (m) that no robot pose of an episode can exceed: a start at most 1.8 m from a goal
    within `goal_bound()`, then `max_steps` control steps at the 0.30 m/s that the motors' control
    range allows, with 5 % to spare for the servo."""
    reach = config.max_steps * C.CONTROL_TIMESTEP * C.MAX_WHEEL_SPEED
    return goal_bound() + C.INITIAL_RADIUS + 1.05 * reach


class DockingTask(base.Task):
    """Reach a goal pose relative to the station; the episode of `episode.py`, one run a time."""

    def __init__(self, config: E.EpisodeConfig, seed: int | None = None, goal: tuple | None = None):
        # dm_control's `random` is not used: each episode draws from its own run's streams.
        super().__init__(random=None)
        self.config = config
        self.seed = int(np.random.SeedSequence().entropy) if seed is None else seed
        self.episode = -1
        self._fixed_goal = None if goal is None else check_goal(config.task, goal)
        self.goal = np.array(C.FIXED_GOAL)
        self._goal_key: bytes | None = None  # the goal whose observation is kept
        self._expert = Expert(config.expert_config)

    @property
    def task(self) -> str:
        return self.config.task

    def initialize_episode(self, physics: Physics) -> None:
        self.episode += 1
        initial, self.goal = draw_run(
            self.config.task, "uniform", self.seed, self.episode, self._fixed_goal,
            self.config.start_radius, self.config.station_scale,
        )  # fmt: skip
        physics.set_robot_pose(*initial)
        self._noises = [E.run_noise(self.config, self.seed, self.episode, initial, self.goal)]
        if self.config.distractors:
            ids = W.mocap_ids(physics.model.ptr, self.config.distractors)
            layout = self._noises[0].layout
            physics.place_mocap(*V.mocap_poses(layout, ids, physics.model.ptr.nmocap))
        self._queue = E.command_queue(self.config, 1)
        self._t = np.zeros(1, dtype=np.int64)
        self._first_reached = np.full(1, -1, dtype=np.int64)
        self._done = self._at_goal = np.zeros(1, bool)
        self._expert.reset(1)
        self._unlabelled: list[tuple[np.ndarray, ...]] = []  # states the expert awaits
        self._observe(physics)

    def _observe(self, physics: Physics) -> None:
        """The scan and goal progress of the current state, once a step, and what the expert
        needs to label it. The expert runs only when its label is asked for (`expert_action`):
        it is most of a step's cost and no observation, reward or end depends on it. It is
        stateful, so it is then fed every state since the last label, in order, exactly as if
        it had run every step (the batched runner's labels, to the bit)."""
        pose = physics.robot_pose()[None]
        distance, colour = physics.scan(self.config.colour_range, self._noises[0].mount_yaw)
        distance, colour = distance[None], colour[None]
        if self.config.distractors or self._noises[0].palette is not None:
            scanned_from = pose.copy()
            scanned_from[0, 2] += self._noises[0].mount_yaw
            shown = E.see_variants(distance, colour, scanned_from, _ONE, self.config, self._noises)
        else:
            shown = distance, colour
        seen = E.perturb_scans(*shown, self.config, _ONE, self._noises)
        self._scan = seen[0][0], seen[1][0]
        reached = goal_reached(*pose_errors(pose, self.goal[None]))
        E.note_goal(self._first_reached, self._t, reached, _ALL)
        self._unlabelled.append((pose, self.goal[None], sees_station(colour)))

    def _catch_up_expert(self) -> np.ndarray:
        """The expert's label of the current state, after feeding it every state not yet fed
        (at most the episode's, since `initialize_episode` starts the expert afresh)."""
        for pose, goal, sees in self._unlabelled:
            self._label = self._expert(pose, goal, _ALL, sees_station=sees)[1][0]
        self._unlabelled.clear()
        return self._label

    def action_spec(self, physics: Physics) -> specs.BoundedArray:
        return specs.BoundedArray(
            (2,), np.float64, -C.MAX_WHEEL_SPEED, C.MAX_WHEEL_SPEED, name="left_right_rim_speed"
        )

    def observation_spec(self, physics: Physics) -> collections.OrderedDict:
        """Bounded specs, so that converters (Gymnasium's Box spaces) get true finite bounds."""
        goal, pose = goal_bound(), pose_bound(self.config)
        return collections.OrderedDict(
            scan_distance=specs.BoundedArray(
                (C.SCAN_RAYS,), np.float32, 0.0, C.SCAN_RANGE, "scan_distance"
            ),
            scan_colour=specs.BoundedArray((C.SCAN_RAYS, 3), np.uint8, 0, 255, "scan_colour"),
            goal=specs.BoundedArray(
                (4,), np.float32, (-goal, -goal, -1, -1), (goal, goal, 1, 1), "goal"
            ),
            privileged_robot_pose=specs.BoundedArray(
                (3,), np.float64, (-pose, -pose, -np.pi), (pose, pose, np.pi),
                "privileged_robot_pose",
            ),
        )  # fmt: skip

    def before_step(self, action, physics: Physics) -> None:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (2,):
            raise ValueError(
                f"action must have shape (2,) (left, right in m/s), got {action.shape}"
            )
        applied = E.apply_command(
            action[None], self.config, _ONE, self._noises, queue=self._queue, what="action"
        )
        physics.set_control(applied[0])

    def after_step(self, physics: Physics) -> None:
        self._t += 1
        self._done, self._at_goal = E.episode_done(self._first_reached, self._t, self.config, _ALL)
        self._observe(physics)

    def get_observation(self, physics: Physics) -> collections.OrderedDict:
        distance, colour = self._scan
        return collections.OrderedDict(
            scan_distance=distance.copy(),
            scan_colour=colour.copy(),
            goal=self._goal_observation(),
            privileged_robot_pose=physics.robot_pose(),
        )

    def _goal_observation(self) -> np.ndarray:
        """`E.goal_observation(self.goal)`, computed again only when the goal changes."""
        key = self.goal.tobytes()
        if key != self._goal_key:
            self._goal_obs, self._goal_key = E.goal_observation(self.goal), key
        return self._goal_obs.copy()

    def get_reward(self, physics: Physics) -> float:
        """In [0, 1]: 1 at the goal, falling with distance (10 cm scale) and heading error."""
        return float(E.reward(*pose_errors(physics.robot_pose(), self.goal)))

    def get_termination(self, physics: Physics) -> float | None:
        """0 at the goal (a terminal state); 1 at the time limit (a truncation)."""
        if self._done[0]:
            return 0.0 if self._at_goal[0] else 1.0
        return None

    def expert_action(self, physics: Physics) -> np.ndarray:
        """The omniscient expert's clamped wheel command at the current state (the label the
        datasets record: the expert sees every step, whoever drives, though it runs only when
        asked)."""
        return self._catch_up_expert().copy()


def _check_seed(seed: object) -> None:
    if seed is not None and (
        isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0
    ):
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")


def load(
    task: str = "fixed_goal",
    *,
    station: str = "mono",
    seed: int | None = None,
    goal: tuple[float, float, float] | None = None,
    **options,
) -> control.Environment:
    """The task as a dm_env Environment: 0.1 s control step; `options` are the other fields of
    `EpisodeConfig` (max_steps, steps_after_goal, wheel_noise, scan_noise, colour_range,
    expert). `goal` (x, y, yaw): aim every episode of a ring_goal task at it (it must lie in the
    ring) rather than at a goal drawn per episode."""
    known = set(E.EpisodeConfig.__dataclass_fields__) - {"task", "station"}
    unknown = set(options) - known
    if unknown:
        raise ValueError(f"unknown option(s) {sorted(unknown)}: known options are {sorted(known)}")
    config = replace(E.EpisodeConfig(task=task, station=station), **options)
    _check_seed(seed)
    return control.Environment(
        # The batched runner's model: the scan is cast once a control step (`Physics.scan`),
        # so the 180 rangefinder sensors would only cost every substep.
        Physics.load(station, rangefinders=False, substeps=config.substeps, variant=config.variant),
        DockingTask(config, seed, goal),
        time_limit=float("inf"),  # the episode's own rule ends it (episode.episode_done)
        control_timestep=C.CONTROL_TIMESTEP,
    )
