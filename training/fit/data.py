"""A generated dataset's splits as in-memory tensors: network inputs and wheel-speed targets.

Scans are held channels-last, (N, 180, 4) with channels R, G, B, distance (m), ray i at angle
-pi + i*2pi/180 (index 90 straight ahead). `batches()` hands the network (B, 4, 180) *views* of
them, which the CPU path of `training.net.scan_net` uses without a copy.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from marxbot_mj.data.dataset import SPLITS, Dataset, DatasetError
from marxbot_mj.episode import tasks
from marxbot_mj.episode.rules import goal_observation
from marxbot_mj.world.scanner import colour_to_float
from training.fit.config import TARGETS
from training.net.config import check_network_fits_task


class DataError(DatasetError):
    """A data folder that cannot be trained on as asked."""


@dataclass
class SplitData(torch.utils.data.Dataset):
    """One split: scan (N, 180, 4), goal (N, 4) or None, target (N, 2) left/right m/s."""

    scan: torch.Tensor
    goal: torch.Tensor | None
    target: torch.Tensor
    position_error: np.ndarray | None = None  # (N,) m from the goal, for scores by distance
    station: torch.Tensor | None = None  # (N, 4) the station's true pose in the robot frame
    robot_pose: np.ndarray | None = None  # (N, 3) x, y, yaw in the station frame (with station)
    goal_pose: np.ndarray | None = None  # (N, 3) likewise (with goal)
    # (N,) int64: each row's steps since its run began (0: a run's first row), from the
    # datasets' episode boundaries; what the scan history is gathered by (`history_rows`).
    run_step: torch.Tensor | None = None
    # Scans per sample `batches` hands the network: 1, the row's own; K > 1, the row's and its
    # run's K - 1 before it (`history_rows`), for the scan-history network (net.history_net).
    history: int = 1

    def __len__(self) -> int:
        return self.target.shape[0]

    def __getitem__(self, index: int) -> tuple[torch.Tensor, ...]:
        if self.history > 1:
            scan = self.scan.index_select(0, self.history_rows(torch.tensor([index]))[0])
            scan = scan.transpose(1, 2)  # (K, 4, 180)
        else:
            scan = self.scan[index].t()
        item = (scan, self.target[index])
        return item if self.goal is None else (item[0], self.goal[index], item[1])

    def history_rows(self, rows: torch.Tensor, history: int | None = None) -> torch.Tensor:
        """(B, K) the rows of the K scans sample `rows` (B,) sees: its own, then its run's
        earlier ones, newest first; where the run has fewer than K so far, its first row
        repeated (a run starts with no history). K: `history`, default the split's."""
        k = self.history if history is None else history
        if self.run_step is None:
            raise DataError("this split holds no run boundaries (run_step): use load_splits")
        rows = torch.as_tensor(rows, dtype=torch.int64, device=self.run_step.device)
        lags = torch.arange(k, device=rows.device)
        return rows[:, None] - torch.minimum(lags[None, :], self.run_step[rows][:, None])

    def chunk_rows(self, chunk: int) -> torch.Tensor:
        """(N, K) the rows of the K commands each row's chunk is trained on: its own, then its
        run's next K - 1; past the run's last row, that row again (the command repeated, not
        masked: a run ends held at the goal, so the network learns to keep to it)."""
        if self.run_step is None:
            raise DataError("this split holds no run boundaries (run_step): use load_splits")
        step = self.run_step.cpu()
        n = len(step)
        starts = step == 0
        starts[0] = True
        run = torch.cumsum(starts.long(), 0) - 1  # each row's run, 0 .. runs - 1
        last = torch.cat([starts.nonzero()[1:, 0] - 1, torch.tensor([n - 1])])[run]
        ahead = torch.arange(n)[:, None] + torch.arange(chunk)[None, :]
        return torch.minimum(ahead, last[:, None]).to(self.target.device)

    def command_targets(self, chunk: int = 1) -> torch.Tensor:
        """(N, 2K) each row's target and its run's next K - 1 (`chunk_rows`): the targets of
        the action-chunking network (training.net.chunk_net); K = 1: `target` itself."""
        if chunk == 1:
            return self.target
        return self.target[self.chunk_rows(chunk)].reshape(len(self), 2 * chunk)

    def with_history(self, history: int) -> SplitData:
        """The same split (no copy) handing the network `history` scans per sample."""
        return replace(self, history=int(history))

    def to(self, device: torch.device | str) -> SplitData:
        goal = None if self.goal is None else self.goal.to(device)
        station = None if self.station is None else self.station.to(device)
        run_step = None if self.run_step is None else self.run_step.to(device)
        return SplitData(
            self.scan.to(device),
            goal,
            self.target.to(device),
            self.position_error,
            station,
            self.robot_pose,
            self.goal_pose,
            run_step,
            self.history,
        )

    def batches(
        self,
        batch_size: int,
        generator: torch.Generator | None = None,
        target: torch.Tensor | None = None,
    ) -> Iterator[tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]]:
        """(scan (B, 4, 180), goal (B, 4) | None, target (B, 2)); shuffled when given a generator.
        `target`: other targets for the same rows (the standardised ones) instead of ours.
        With `history` K > 1 the scans are (B*K, 4, 180), sample b's K scans (`history_rows`)
        rows b*K .. b*K+K-1, gathered per batch (the split holds each scan once).

        The last batch is the remainder (smaller), as with a DataLoader without drop_last.
        """
        n = len(self)
        targets = self.target if target is None else target
        order = None
        if generator is not None:
            order = torch.randperm(n, generator=generator, device=generator.device)
            order = order.to(targets.device)
        for start in range(0, n, batch_size):
            if self.history > 1:
                rows = torch.arange(start, min(start + batch_size, n), device=targets.device)
                rows = rows if order is None else order[start : start + batch_size]
                gathered = self.history_rows(rows).reshape(-1).to(self.scan.device)
                scan = self.scan.index_select(0, gathered)
                chosen = targets.index_select(0, rows)
                goal = None if self.goal is None else self.goal.index_select(0, rows)
            elif order is None:
                rows = slice(start, start + batch_size)
                scan, chosen = self.scan[rows], targets[rows]
                goal = None if self.goal is None else self.goal[rows]
            else:
                rows = order[start : start + batch_size]
                scan, chosen = self.scan.index_select(0, rows), targets.index_select(0, rows)
                goal = None if self.goal is None else self.goal.index_select(0, rows)
            yield scan.transpose(1, 2), goal, chosen


def scan_features(scan_distance: np.ndarray, scan_colour: np.ndarray) -> np.ndarray:
    """(N, 180) metres and (N, 180, 3) uint8 RGB -> (N, 180, 4) float32, channels R, G, B in
    [0, 1] and distance."""
    if np.asarray(scan_colour).dtype != np.uint8:
        raise TypeError(f"scan_colour must be uint8 RGB, got {np.asarray(scan_colour).dtype}")
    distance = np.asarray(scan_distance, dtype=np.float32)[..., None]
    return np.concatenate([colour_to_float(scan_colour), distance], axis=-1)


def goal_features(goal_pose: np.ndarray) -> np.ndarray:
    """(N, 3) x, y, yaw -> (N, 4) float32 x, y, cos yaw, sin yaw (no wrap-around at +-pi)."""
    return goal_observation(np.asarray(goal_pose, dtype=np.float64))


def station_in_robot_frame(robot_pose: np.ndarray) -> np.ndarray:
    """(N, 3) robot x, y, heading in the station frame -> (N, 4) float32: the station's origin
    in the robot frame, x, y (m), cos and sin of its heading there."""
    x, y, heading = np.asarray(robot_pose, dtype=np.float64).T
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([-(c * x + s * y), s * x - c * y, c, -s], axis=1).astype(np.float32)


def open_dataset(data_dir: str | Path) -> Dataset:
    """`Dataset.open` with the errors a user can cause named, each with its fix."""
    path = Path(data_dir)
    if not path.exists():
        raise DataError(
            f"--data {path} does not exist; make one with `marxbot-mj generate --out {path}`"
        )
    dataset = Dataset.open(path, verify=True)  # every block against its checksum: ~1 s
    if not dataset.complete:
        raise DataError(
            f"{path} holds an unfinished dataset; finish it first by running the same "
            f"`marxbot-mj generate --out {path}` again (it resumes)"
        )
    return dataset


def load_splits(
    datasets: Dataset | str | Path | Sequence[Dataset | str | Path],
    *,
    goal: bool,
    target: str = "expert_command_clamped",
    splits: Sequence[str] = SPLITS,
    station: bool = False,
    history: int = 1,
) -> dict[str, SplitData]:
    """Each split in memory, the datasets' rows one after another (DAgger aggregates the rounds'
    datasets this way; each keeps its own split by run). `goal`: include the network's goal
    input (Task 2 networks); `station`: the station's true pose in the robot frame (what a
    network that estimates it is trained against); `history`: the scans per sample the splits'
    batches hand the network (`SplitData.history`; the scan-history network's K)."""
    if target not in TARGETS:
        raise DataError(f"unknown target {target!r}; choose one of {TARGETS}")
    if isinstance(datasets, Dataset | str | Path):
        datasets = [datasets]
    opened = [d if isinstance(d, Dataset) else open_dataset(d) for d in datasets]
    for dataset in opened:
        try:
            check_network_fits_task(goal, dataset.config.get("task"), f"the dataset {dataset.path}")
        except ValueError as error:
            raise DataError(str(error)) from None
    keys = ["scan_distance", "scan_colour", "position_error", target]
    keys += ["goal_pose"] if goal else []
    keys += ["robot_pose"] if station else []
    result = {}
    for split in splits:
        parts = [dataset.steps(split, keys) for dataset in opened]
        steps = {k: np.concatenate([p[k] for p in parts]) for k in keys}
        run_step = np.concatenate([_run_steps(dataset, split) for dataset in opened])
        if len(steps[target]) == 0:
            where = ", ".join(str(d.path) for d in opened)
            raise DataError(f"the {split} split of {where} is empty; generate more runs (--runs)")
        result[split] = SplitData(
            scan=torch.from_numpy(scan_features(steps["scan_distance"], steps["scan_colour"])),
            goal=torch.from_numpy(goal_features(steps["goal_pose"])) if goal else None,
            target=torch.from_numpy(np.asarray(steps[target], dtype=np.float32)),
            position_error=steps["position_error"],
            station=torch.from_numpy(station_in_robot_frame(steps["robot_pose"]))
            if station
            else None,
            robot_pose=steps["robot_pose"] if station else None,
            goal_pose=steps["goal_pose"] if goal else None,
            run_step=torch.from_numpy(run_step),
            history=int(history),
        )
    return result


def _run_steps(dataset: Dataset, split: str) -> np.ndarray:
    """(rows of `split`,) int64: each row's steps since its run began, in `Dataset.steps`'
    order (the split's runs one after another), from the episode boundaries."""
    lengths = np.diff(np.concatenate([[0], dataset.episode_ends])).astype(np.int64)
    chosen = lengths[dataset.runs["split"] == SPLITS.index(split)]
    starts = np.repeat(np.cumsum(chosen) - chosen, chosen)
    return np.arange(int(chosen.sum()), dtype=np.int64) - starts


def channel_stats(split: SplitData) -> dict[str, list[float]]:
    """Per-channel mean and standard deviation of the scans (R, G, B, distance)."""
    flat = split.scan.reshape(-1, split.scan.shape[-1]).double()
    return {"mean": flat.mean(0).tolist(), "std": flat.std(0).tolist()}


def write_synthetic_dataset(
    path: str | Path,
    runs: int = 20,
    steps_per_run: int = 16,
    *,
    seed: int = 0,
    task: str = "fixed_goal",
) -> Dataset:
    """A small dataset whose wheel speeds are a smooth function of the scan, for tests and demos.

    Each scan sees one red blob at a random bearing and range on a grey background at 1.5 m; the
    target turns towards the blob (angular = 2.5 sin bearing) and slows near it. In `ring_goal`
    datasets the goal varies per run and adds to the linear speed, so only a goal-conditioned
    network can fit them.
    """
    from marxbot_mj.data.dataset import RUN_KEYS, STEP_KEYS, split_assignment
    from marxbot_mj.data.writer import DatasetWriter
    from marxbot_mj.world.constants import AXLE, MAX_WHEEL_SPEED, SCAN_RANGE, SCAN_RAYS

    rng = np.random.default_rng(seed)
    n = runs * steps_per_run
    angles = -np.pi + np.arange(SCAN_RAYS) * 2 * np.pi / SCAN_RAYS
    bearing = rng.uniform(-np.pi, np.pi, n)
    distance = rng.uniform(0.2, 1.2, n)
    gap = np.angle(np.exp(1j * (angles[None, :] - bearing[:, None])))
    bump = np.exp(-0.5 * (gap / 0.12) ** 2)
    scan_distance = (SCAN_RANGE - (SCAN_RANGE - distance[:, None]) * bump).astype(np.float32)
    red = bump[..., None] * (np.array([0.839, 0.153, 0.157]) - 0.5)
    colour = np.round((0.5 + red) * 255).astype(np.uint8)
    goal_run = np.zeros((runs, 3))
    if tasks.get(task).goal_conditioned:
        goal_run = np.stack(
            [rng.uniform(-1, 1, runs), rng.uniform(-1, 1, runs), rng.uniform(-np.pi, np.pi, runs)],
            -1,
        )
    goal = np.repeat(goal_run, steps_per_run, axis=0)
    linear = 0.2 * (distance - 0.2) + 0.05 * goal[:, 0]
    angular = 2.5 * np.sin(bearing)
    command = np.stack([linear - angular * AXLE / 2, linear + angular * AXLE / 2], -1)
    clamped = np.clip(command, -MAX_WHEEL_SPEED, MAX_WHEEL_SPEED)
    zeros = np.zeros(n, dtype=np.float32)
    steps = {
        "scan_distance": scan_distance,
        "scan_colour": colour,
        # Facing +x with the blob at the station's origin, so the scan shows the station's pose.
        "robot_pose": np.stack(
            [-distance * np.cos(bearing), -distance * np.sin(bearing), zeros], 1
        ),
        "goal_pose": goal,
        "expert_command": command.astype(np.float32),
        "expert_command_clamped": clamped.astype(np.float32),
        "applied_command": clamped.astype(np.float32),
        "position_error": np.abs(distance - 0.2).astype(np.float32),  # where v is 0: the goal
        "heading_error": zeros,
        "goal_reached": zeros.astype(bool),
        "station_contact": zeros.astype(bool),
    }
    run_data = {
        "length": np.full(runs, steps_per_run),
        "seed": np.arange(runs, dtype=np.uint64),
        "initial_pose": np.zeros((runs, 3)),
        "goal_pose": goal_run,
        "reached": np.ones(runs, dtype=bool),
        "steps_to_goal": np.full(runs, steps_per_run, dtype=np.int32),
        "split": split_assignment(runs, seed),
    }
    # Keys this generator does not model are zeros, so it follows the dataset schema as it grows.
    for table, keys, rows in ((steps, STEP_KEYS, n), (run_data, RUN_KEYS, runs)):
        for name, (shape, dtype, _) in keys.items():
            table.setdefault(name, np.zeros((rows, *shape), dtype=dtype))
    config = {"task": task, "station": "poly", "synthetic": True, "runs": runs, "seed": seed}
    writer = DatasetWriter(path, {"config": config}, overwrite=True)
    writer.append(steps, run_data)
    writer.finish({"runs": runs, "samples": n})
    return Dataset.open(path)
