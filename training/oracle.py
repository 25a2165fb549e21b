"""How learnable are a dataset's labels from the true state? An upper bound for any network.

Fits an MLP to the expert's clamped commands from the *true* relative poses (the goal and the
station in the robot frame: what a perfectly localising network would know) and scores it on
the validation split, overall and by distance to the goal. Where even this fit is poor, the
labels are not a function of the state (the expert remembers its plan, gear or mode), and no
network that sees one scan can reproduce them.

With `--closed-loop N` the fitted MLP then drives N fresh starts of the dataset's task in
physics from the true poses: whether labels fitted this well dock at all, with perfect
perception (if they do not, no network that sees a scan will).

    python -m training.oracle DATA [--epochs 10] [--seed 0] [--closed-loop 500 --eval-seed 11]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from marxbot_mj.scores import command_scores, scores_by_band
from training.data import goal_features, open_dataset, station_in_robot_frame
from training.models import robot_frame

HIDDEN = (256, 256, 128)
KEYS = ["robot_pose", "goal_pose", "expert_command_clamped", "position_error"]


def relative_poses(robot_pose: np.ndarray, goal_pose: np.ndarray) -> np.ndarray:
    """(N, 8): the goal (x, y, cos, sin of its heading) and the station's origin pose in the
    robot frame (`training.models.robot_frame`, here from the true poses)."""
    station = torch.from_numpy(station_in_robot_frame(robot_pose))
    goal = torch.from_numpy(goal_features(goal_pose))
    return robot_frame(station, goal).numpy()


def oracle_fit(
    data_dir: str | Path,
    *,
    epochs: int = 10,
    seed: int = 0,
    closed_loop: int = 0,
    eval_seed: int = 11,
) -> dict[str, Any]:
    """Validation scores of an MLP fitted on the true relative poses (see the module doc), and
    with `closed_loop` > 0 its closed-loop scores on that many starts of `eval_seed`."""
    dataset = open_dataset(data_dir)
    train, val = (dataset.steps(split, KEYS) for split in ("train", "validation"))
    x_train = torch.from_numpy(relative_poses(train["robot_pose"], train["goal_pose"]))
    x_val = torch.from_numpy(relative_poses(val["robot_pose"], val["goal_pose"]))
    y_train = torch.from_numpy(np.asarray(train["expert_command_clamped"], np.float32))
    mean, std = y_train.mean(0), y_train.std(0).clamp_min(1e-6)
    generator = torch.Generator().manual_seed(seed)
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        sizes = (8, *HIDDEN)
        layers: list[torch.nn.Module] = []
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            layers += [torch.nn.Linear(a, b), torch.nn.ReLU()]
        net = torch.nn.Sequential(*layers, torch.nn.Linear(HIDDEN[-1], 2))
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    z_train = (y_train - mean) / std
    for _ in range(epochs):
        order = torch.randperm(len(x_train), generator=generator)
        for start in range(0, len(order), 256):
            rows = order[start : start + 256]
            loss = torch.nn.functional.mse_loss(net(x_train[rows]), z_train[rows])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    with torch.no_grad():
        prediction = (net(x_val) * std + mean).numpy()
    target = np.asarray(val["expert_command_clamped"], np.float64)
    result = {
        "dataset": str(data_dir),
        "epochs": epochs,
        "validation": command_scores(prediction, target),
        "by_distance": scores_by_band(prediction, target, val["position_error"]),
    }
    if closed_loop:

        def policy(robot_pose: np.ndarray, goal_pose: np.ndarray) -> np.ndarray:
            x = torch.from_numpy(relative_poses(robot_pose, goal_pose))
            with torch.no_grad():
                return (net(x) * std + mean).double().numpy()

        result["closed_loop"] = drive_from_true_poses(
            policy, episode_of(dataset), closed_loop, eval_seed
        )
    return result


def episode_of(dataset) -> Any:
    """The EpisodeConfig a dataset's runs played."""
    from dataclasses import fields

    from marxbot_mj.episode import EpisodeConfig

    names = {f.name for f in fields(EpisodeConfig)}
    return EpisodeConfig(**{k: v for k, v in dataset.config.items() if k in names})


class _TruePosePolicy:
    """A runner `Policy` that drives from the true poses: `command(robot_pose, goal_pose)`."""

    def __init__(self, command) -> None:
        self.command = command

    def reset(self, n_runs: int) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        return self.command(obs.robot_pose, obs.goal_pose)


def drive_from_true_poses(policy, episode, runs: int, seed: int) -> dict[str, Any]:
    """Docking and strict success, final error and contact of `policy(robot_pose, goal_pose)
    -> wheel speeds` (N, 2) driving `runs` uniform starts of `seed` in physics, by the episode's
    rules (the runner's, as an evaluation plays them)."""
    import dataclasses

    from marxbot_mj.geometry import docked, goal_reached, pose_errors
    from marxbot_mj.runner import BatchRunner
    from marxbot_mj.runs import draw_runs

    initial, goals = draw_runs(episode.task, "uniform", seed, runs)
    # The cheapest expert: its labels are not used, only the episode's rules. One lane: the
    # policy may keep state, and a second lane would drive a copy of it from another thread.
    runner = BatchRunner(dataclasses.replace(episode, expert="paper"), runs, threads=1)
    final, touched = np.empty((runs, 3)), np.zeros(runs, bool)
    for run, steps, result in runner.run(initial, goals, _TruePosePolicy(policy), seed=seed):
        final[run], touched[run] = result["final_pose"], steps["station_contact"].any()
    position, heading = pose_errors(final, goals)
    return {
        "runs": runs,
        "seed": seed,
        "success_docking": float(docked(position, heading).mean()),
        "success_strict": float(goal_reached(position, heading).mean()),
        "final_position_error_m_median": float(np.median(position)),
        "station_contact_fraction": float(touched.mean()),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.oracle", description=__doc__)
    parser.add_argument("data", type=Path, help="a dataset folder (marxbot-mj generate --out)")
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--closed-loop", type=int, default=0, help="runs to drive (0: none)")
    parser.add_argument("--eval-seed", type=int, default=11, help="seed of those runs' starts")
    args = parser.parse_args(argv)
    if args.epochs < 1:
        parser.error(f"--epochs must be at least 1, got {args.epochs}")
    if args.closed_loop < 0:
        parser.error(f"--closed-loop must be >= 0, got {args.closed_loop}")
    result = oracle_fit(
        args.data,
        epochs=args.epochs,
        seed=args.seed,
        closed_loop=args.closed_loop,
        eval_seed=args.eval_seed,
    )
    v = result["validation"]
    print(f"{args.data}: validation R² linear {v['r2_linear']:.3f}, angular {v['r2_angular']:.3f}")
    for band, s in result["by_distance"].items():
        if "r2_linear" in s:
            print(
                f"  {band}: {s['r2_linear']:.2f} / {s['r2_angular']:.2f} ({s['samples']} samples)"
            )
    print(json.dumps(result["validation"]))
    if "closed_loop" in result:
        print("closed loop from the true poses:", json.dumps(result["closed_loop"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
