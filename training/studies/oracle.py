"""How learnable are a dataset's labels from the true state? An upper bound for any network.

Fits an MLP to the expert's clamped commands from the *true* relative poses (the goal and the
station in the robot frame: what a perfectly localising network would know) and scores it on
the validation split, overall and by distance to the goal. Where even this fit is poor, the
labels are not a function of the state (the expert remembers its plan, gear or mode), and no
network that sees one scan can reproduce them.

With `--closed-loop N` the fitted MLP then drives N fresh starts of the dataset's task in
physics from the true poses: whether labels fitted this well dock at all, with perfect
perception (if they do not, no network that sees a scan will). `--station-error CM:DEG,...`
drives the same starts again for each level, the station's pose in the robot frame seen with a
per-run error (normal, that standard deviation in cm on each axis and in degrees of heading):
how precisely a network must localise the station to dock.

    python -m training.studies.oracle DATA [--epochs 10] [--seed 0]
        [--closed-loop 500 --eval-seed 11]
        [--station-error 0.5:0.5,1:1]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from marxbot_mj.metrics.scores import command_scores, scores_by_band
from training.fit.control_fit import fit_mlp, mlp_forward
from training.fit.data import goal_features, open_dataset, station_in_robot_frame
from training.net.pose_net import CONTROL_HIDDEN, robot_frame

KEYS = ["robot_pose", "goal_pose", "expert_command_clamped", "position_error"]


def relative_poses(robot_pose: np.ndarray, goal_pose: np.ndarray) -> np.ndarray:
    """(N, 8): the goal (x, y, cos, sin of its heading) and the station's origin pose in the
    robot frame (`training.net.pose_net.robot_frame`, here from the true poses)."""
    station = torch.from_numpy(station_in_robot_frame(robot_pose))
    goal = torch.from_numpy(goal_features(goal_pose))
    return robot_frame(station, goal).numpy()


def misperceived(robot_pose: np.ndarray, error: np.ndarray) -> np.ndarray:
    """(N, 3) the robot's pose in the station frame as seen by a network whose estimate of the
    station's pose in the robot frame is off by `error` (N, 3: x, y in m, heading in rad)."""
    x, y, c, s = station_in_robot_frame(robot_pose).astype(np.float64).T
    x, y, heading = x + error[:, 0], y + error[:, 1], np.arctan2(s, c) + error[:, 2]
    c, s = np.cos(heading), np.sin(heading)  # the robot's heading in the station frame: -heading
    return np.stack([-(c * x + s * y), s * x - c * y, -heading], axis=1)


def oracle_fit(
    data_dir: str | Path,
    *,
    epochs: int = 10,
    seed: int = 0,
    closed_loop: int = 0,
    eval_seed: int = 11,
    station_errors: tuple[tuple[float, float], ...] = (),
) -> dict[str, Any]:
    """Validation scores of an MLP fitted on the true relative poses (see the module doc), and
    with `closed_loop` > 0 its closed-loop scores on that many starts of `eval_seed`, from the
    true poses and for each (sigma m, sigma rad) of `station_errors` from misperceived ones."""
    dataset = open_dataset(data_dir)
    train, val = (dataset.steps(split, KEYS) for split in ("train", "validation"))
    x_train = torch.from_numpy(relative_poses(train["robot_pose"], train["goal_pose"]))
    x_val = torch.from_numpy(relative_poses(val["robot_pose"], val["goal_pose"]))
    y_train = torch.from_numpy(np.asarray(train["expert_command_clamped"], np.float32))
    mean, std = y_train.mean(0), y_train.std(0).clamp_min(1e-6)
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        sizes = (8, *CONTROL_HIDDEN, 2)  # the pose network's control head
        layers = [torch.nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
    fit_mlp(layers, x_train, (y_train - mean) / std, epochs=epochs, seed=seed)

    def net(x: torch.Tensor) -> torch.Tensor:
        return mlp_forward(layers, x)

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

        episode = episode_of(dataset)
        result["closed_loop"] = drive_from_true_poses(policy, episode, closed_loop, eval_seed)
        result["closed_loop_station_error"] = [
            drive_from_true_poses(policy, episode, closed_loop, eval_seed, station_error=error)
            for error in station_errors
        ]
    return result


def episode_of(dataset) -> Any:
    """The EpisodeConfig a dataset's runs played."""
    from dataclasses import fields

    from marxbot_mj.episode.rules import EpisodeConfig

    names = {f.name for f in fields(EpisodeConfig)}
    return EpisodeConfig(**{k: v for k, v in dataset.config.items() if k in names})


class _TruePosePolicy:
    """A runner `Policy` that drives from the true poses: `command(robot_pose, goal_pose)`;
    with `error` (runs, 3), from each run's misperceived pose (`misperceived`)."""

    def __init__(self, command, error: np.ndarray | None = None) -> None:
        self.command, self.error = command, error

    def reset(self, n_runs: int) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        pose = obs.robot_pose
        if self.error is not None:  # slots without a run (-1) are ignored: any row will do
            pose = misperceived(pose, self.error[np.maximum(obs.run, 0)])
        return self.command(pose, obs.goal_pose)


def drive_from_true_poses(
    policy, episode, runs: int, seed: int, station_error: tuple[float, float] = (0.0, 0.0)
) -> dict[str, Any]:
    """Docking and strict success, final error and contact of `policy(robot_pose, goal_pose)
    -> wheel speeds` (N, 2) driving `runs` uniform starts of `seed` in physics, by the episode's
    rules (the runner's, as an evaluation plays them). `station_error` (sigma m, sigma rad):
    each run sees the station's pose in the robot frame off by a constant error drawn from
    normals of those deviations (x, y; heading), as a network's estimate is off by a bias that
    varies slowly with the pose."""
    import dataclasses

    from marxbot_mj.episode.runs import draw_runs
    from marxbot_mj.runner.batch import BatchRunner
    from marxbot_mj.world.geometry import docked, goal_reached, pose_errors

    initial, goals = draw_runs(episode.task, "uniform", seed, runs)
    # The cheapest expert: its labels are not used, only the episode's rules. One lane: the
    # policy may keep state, and a second lane would drive a copy of it from another thread.
    runner = BatchRunner(dataclasses.replace(episode, expert="paper"), runs, threads=1)
    sigma_m, sigma_rad = station_error
    error = None
    if sigma_m or sigma_rad:  # a stream of its own: the starts stay those of `seed`
        error = np.random.default_rng([seed, 1]).normal(size=(runs, 3))
        error *= [sigma_m, sigma_m, sigma_rad]
    final, touched = np.empty((runs, 3)), np.zeros(runs, bool)
    lanes = runner.run(initial, goals, _TruePosePolicy(policy, error), seed=seed)
    for run, steps, result in lanes:
        final[run], touched[run] = result["final_pose"], steps["station_contact"].any()
    position, heading = pose_errors(final, goals)
    return {
        "runs": runs,
        "seed": seed,
        "station_error_sigma_m": sigma_m,
        "station_error_sigma_deg": float(np.degrees(sigma_rad)),
        "success_docking": float(docked(position, heading).mean()),
        "success_strict": float(goal_reached(position, heading).mean()),
        "final_position_error_m_median": float(np.median(position)),
        "station_contact_fraction": float(touched.mean()),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.studies.oracle", description=__doc__)
    parser.add_argument("data", type=Path, help="a dataset folder (marxbot-mj generate --out)")
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--closed-loop", type=int, default=0, help="runs to drive (0: none)")
    parser.add_argument("--eval-seed", type=int, default=11, help="seed of those runs' starts")
    parser.add_argument(
        "--station-error",
        type=_station_errors,
        default=(),
        metavar="CM:DEG,...",
        help="with --closed-loop: drive the starts again for each level, the station's pose "
        "seen off by a per-run normal error of that deviation (cm per axis : degrees)",
    )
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
        station_errors=args.station_error,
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
        for scores in result["closed_loop_station_error"]:
            print("closed loop, station seen with an error:", json.dumps(scores))
    return 0


def _station_errors(text: str) -> tuple[tuple[float, float], ...]:
    """'0.5:1,1:1' -> ((0.005 m, 1° in rad), (0.01 m, 1° in rad))."""
    levels = []
    for item in text.split(","):
        try:
            cm, deg = (float(part) for part in item.split(":"))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{item!r} is not CM:DEG (e.g. 0.5:1 for 5 mm per axis and 1°)"
            ) from None
        if not (cm >= 0 and deg >= 0 and np.isfinite(cm) and np.isfinite(deg)):
            raise argparse.ArgumentTypeError(f"{item!r}: deviations must be finite and >= 0")
        levels.append((cm / 100, float(np.radians(deg))))
    return tuple(levels)


if __name__ == "__main__":
    raise SystemExit(main())
