"""How closely the Warp backend follows the MuJoCo one (docs/WARP.md's agreement figures).

    python tools/warp_agreement.py --json docs/benchmarks/warp_agreement.json

Needs the `gpu` extra. Three measurements on Warp's device (`--device`, default cpu), the
MuJoCo backend beside it, Task 1 poly, the 'smooth' expert:

* open loop: the expert's commands of a MuJoCo-backend run (`--open-runs` runs of 50 control
  steps) replayed on both backends from the same starts: the largest pose gap after 10 and 50
  steps, the largest gap between the scans cast from the same poses and how many rays' colours
  differ, how many steps' station contacts differ;
* closed loop: the expert driving on each backend through `BatchRunner.run` (`--closed-runs`
  runs): verdicts and lengths that differ, the largest final-position gap.

Writes them with the command, commit, CPU, date and the packages' versions.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

STEPS = 50


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def open_loop(runs: int, device: str) -> dict:
    from marxbot_mj.episode.rules import EpisodeConfig
    from marxbot_mj.episode.runs import draw_runs
    from marxbot_mj.runner.mujoco_backend import MujocoBatchBackend
    from marxbot_mj.runner.rollout import expert_commands
    from marxbot_mj.runner.warp_backend import WarpBackend
    from marxbot_mj.world.scene import build_model, build_static_model

    config = EpisodeConfig()
    model = build_model(config.station, rangefinders=False)
    static = build_static_model(config.station)
    initial, goals = draw_runs(config.task, "uniform", 3, runs)
    rows = np.arange(runs)
    mj = MujocoBatchBackend(model, static, runs, 1)
    commands = expert_commands(mj, config, initial, goals, STEPS)
    wb = WarpBackend(model, static, runs, device)
    mj.reset(rows, initial)
    wb.reset(rows, initial)
    gaps, yaws, scan_gap, colours, contacts = [], [], 0.0, 0, 0
    for command in commands:
        mj.step(rows, command)
        wb.step(rows, command)
        pm, pw = mj.poses(runs), wb.poses(runs)
        gaps.append(float(np.max(np.linalg.norm(pw[:, :2] - pm[:, :2], axis=1))))
        yaws.append(float(np.max(np.abs(_wrap(pw[:, 2] - pm[:, 2])))))
        contacts += int(np.sum(wb.contacts(runs) != mj.contacts(runs)))
        dm, cm = mj.scan(rows, pm, config.colour_range)
        dw, cw = wb.scan(rows, pm, config.colour_range)
        differ = np.any(cm != cw, axis=-1)
        colours += int(differ.sum())
        scan_gap = max(scan_gap, float(np.max(np.abs(dw[~differ] - dm[~differ]))))
    return {
        "runs": runs,
        "steps": STEPS,
        "pose_gap_m_after_10": max(gaps[:10]),
        "pose_gap_m_after_50": max(gaps),
        "yaw_gap_rad_after_50": max(yaws),
        "scan_distance_gap_m": scan_gap,
        "rays": runs * STEPS * len(dm[0]),
        "rays_colour_differs": colours,
        "contact_steps_differ": contacts,
    }


def closed_loop(runs: int, device: str) -> dict:
    from marxbot_mj.episode.rules import EpisodeConfig
    from marxbot_mj.episode.runs import draw_runs
    from marxbot_mj.runner.backend import Simulator
    from marxbot_mj.runner.batch import BatchRunner

    config = EpisodeConfig()
    initial, goals = draw_runs(config.task, "uniform", 8, runs)
    played, record = {}, {}
    for name, simulator in (("mujoco", None), ("warp", Simulator("warp", device))):
        runner = BatchRunner(config, runs, threads=1, simulator=simulator)
        record[name] = runner.record()
        played[name] = {r: res for r, _, res in runner.run(initial, goals)}
    cpu, warp = played["mujoco"], played["warp"]
    order = range(runs)
    final = [np.linalg.norm(warp[r]["final_pose"][:2] - cpu[r]["final_pose"][:2]) for r in order]
    return {
        "runs": runs,
        "simulation": record["warp"],
        "reached_mujoco": sum(cpu[r]["reached"] for r in order),
        "verdicts_differ": sum(cpu[r]["reached"] != warp[r]["reached"] for r in order),
        "lengths_differ": sum(cpu[r]["length"] != warp[r]["length"] for r in order),
        "final_position_gap_m": float(max(final)),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--open-runs", type=int, default=32)
    parser.add_argument("--closed-runs", type=int, default=128)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    from marxbot_mj.data.provenance import provenance

    record = {
        **provenance(),
        "command": " ".join(["python tools/warp_agreement.py", *sys.argv[1:]]),
        "open_loop": open_loop(args.open_runs, args.device),
        "closed_loop": closed_loop(args.closed_runs, args.device),
    }
    from marxbot_mj.data.output import publish_record

    publish_record(record, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
