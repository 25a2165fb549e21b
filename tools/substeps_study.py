"""Physics substeps per 0.1 s control step (issue 33, item 3): fidelity and speed at 10, 5, 2.

    python tools/substeps_study.py --runs 500 --task2-runs 300 --controller-runs 300 \\
        --threads 2 --json docs/benchmarks/substeps.json

Measured at each setting, on a development seed (docs/results/SEEDS.md; not report figures):

* motion: the tests' motion checks (tests/test_physics.py) as numbers: drives from rest at
  fixed wheel speeds against the exact unicycle arc (`expert.unicycle.arc_step`) and against the
  10-substep pose; drives into the station; 60 s of random commands (flatness, warnings, and
  each control step's pose against the arc of its command from where the step began);
* the expert's success on Task 1 (poly, 'smooth') and Task 2 (ring goals, 'replanning');
* the released controller `models/task1-poly` driving from the same starts;
* speed: Task 1 expert generation and bare batched stepping replaying the same runs' commands
  (`bench._bare_replay_control_steps_per_s`), in interleaved rounds, ratios taken per round.
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SETTINGS = (10, 5, 2)
SEED = 4242  # development seed (docs/results/SEEDS.md)
CONTROLLER = "models/task1-poly"

# Drives from rest, as the tests make them: (name, start pose, wheel command, seconds).
DRIVES = (
    ("straight yaw 0", (-2.0, -2.0, 0.0), (0.2, 0.2), 2.0),
    ("straight yaw 2", (-2.0, -2.0, 2.0), (0.2, 0.2), 2.0),
    ("straight yaw -2.5", (-2.0, -2.0, -2.5), (0.2, 0.2), 2.0),
    ("backwards", (-2.0, 2.0, 0.0), (-0.2, -0.2), 2.0),
    ("turn left", (2.0, -2.0, 0.3), (-0.075, 0.075), 1.0),
    ("turn right", (2.0, -2.0, 0.3), (0.075, -0.075), 1.0),
    ("clamped", (-2.0, 2.0, 0.0), (1.0, 1.0), 1.0),
    ("arc 3 s", (-1.5, -2.5, 0.5), (0.1, 0.2), 3.0),  # ours: both wheels and a curvature
)
R = 0.085  # the robot's radius (tests/test_physics.py)
# Into the station at full speed for 2.5 s: (name, start, axis that stops, stop coordinate).
INTO_STATION = (
    ("back wall from the cavity", (0.15, 0.0, np.pi), 0, -0.07 + R),
    ("back wall from behind", (-0.6, 0.0, 0.0), 0, -0.17 - R),
    ("arm +y from outside", (0.03, 0.5, -np.pi / 2), 1, 0.20 + R),
    ("arm -y from outside", (0.03, -0.5, np.pi / 2), 1, -0.20 - R),
    ("arm +y tip from the front", (0.6, 0.15, np.pi), 0, 0.23 + R),
)


def _warnings(physics) -> int:
    return int(sum(w.number for w in physics.data.warning))


def _drive(physics, start, command, seconds):
    """The test's drive: per-substep poses (n, 3) and touches (n,), the warnings it raised."""
    before = _warnings(physics)
    physics.set_robot_pose(*start)
    physics.set_control(list(command))
    n = int(round(seconds / physics.timestep()))
    poses, touches = np.zeros((n, 3)), np.zeros(n, bool)
    for k in range(n):
        physics.step()
        poses[k], touches[k] = physics.robot_pose(), physics.touches_station()
    return poses, touches, _warnings(physics) - before


def _pose_error(a, b) -> tuple[float, float]:
    """(mm, mrad) between poses a and b."""
    from marxbot_mj.world.geometry import wrap_angle

    return float(np.hypot(*(a[:2] - b[:2])) * 1e3), float(abs(wrap_angle(a[2] - b[2])) * 1e3)


def _drives(physics) -> dict:
    from marxbot_mj.expert.unicycle import arc_step
    from marxbot_mj.world import constants as C
    from marxbot_mj.world.geometry import wrap_angle

    out = {}
    for name, start, command, seconds in DRIVES:
        poses, _, warnings = _drive(physics, start, command, seconds)
        wheels = np.clip(command, -C.MAX_WHEEL_SPEED, C.MAX_WHEEL_SPEED)
        exact = arc_step(np.array([start]), wheels[None], C.AXLE, seconds)[0]
        mm, mrad = _pose_error(poses[-1], exact)
        speed = physics.wheel_speeds()
        moved = poses[-1, :2] - np.array(start[:2])
        turned = float(wrap_angle(poses[-1, 2] - start[2]))
        heading = np.array([np.cos(start[2]), np.sin(start[2])])
        ok = bool(np.allclose(speed, wheels, rtol=0.03))  # the tests' checks, case by case
        if name.startswith("straight"):
            ok &= abs(np.hypot(*moved) / 0.4 - 1) <= 0.03 and abs(moved @ heading / 0.4 - 1) <= 0.03
            ok &= abs(turned) < 0.01
        elif name == "backwards":
            ok &= abs(moved[0] / -0.4 - 1) <= 0.03 and abs(moved[1]) < 0.005
        elif name.startswith("turn"):
            ok &= abs(turned / np.sign(command[1]) - 1) <= 0.03 and np.hypot(*moved) < 0.005
        elif name == "clamped":
            ok &= bool(moved[0] < 0.3 * 1.03)
        out[name] = {
            "final_pose": poses[-1].tolist(),
            "vs_unicycle_mm": mm,
            "vs_unicycle_mrad": mrad,
            "wheel_speed_error_pct": float(np.max(np.abs(speed / wheels - 1)) * 100),
            "warnings": warnings,
            "test_passes": bool(ok and not warnings) if name != "arc 3 s" else None,
        }
    return out


def _station(physics) -> dict:
    from marxbot_mj.world.geometry import wrap_angle

    out = {}
    for name, start, axis, stop in INTO_STATION:
        poses, touches, warnings = _drive(physics, start, (0.3, 0.3), 2.5)
        last = int(round(0.5 / physics.timestep()))  # the last 0.5 s, whatever the substep
        final = poses[-1]
        face = abs(final[axis] - stop)
        deflected = abs(final[1 - axis] - start[1 - axis])
        moving = float(np.abs(poses[-last:, :2] - final[:2]).max())
        touching = bool(touches[-last:].all())
        ok = face <= 0.003 and deflected <= 0.003 and abs(wrap_angle(final[2] - start[2])) < 0.02
        ok &= abs(physics.robot_height()) < 0.003 and physics.robot_tilt() < 0.03
        ok &= moving < 0.002 and touching and not warnings
        out[name] = {
            "from_face_mm": float(face * 1e3),
            "deflected_mm": float(deflected * 1e3),
            "moving_last_half_s_mm": moving * 1e3,
            "touching_last_half_s": touching,
            "warnings": warnings,
            "test_passes": bool(ok),
        }
    return out


def _random(physics, substeps: int) -> dict:
    """The test's 60 s of random commands, and each control step against its exact arc."""
    from marxbot_mj.expert.unicycle import arc_step
    from marxbot_mj.world import constants as C

    rng = np.random.default_rng(3)
    before = _warnings(physics)
    physics.set_robot_pose(0.8, 0.3, 1.0)
    heights, tilts, step_mm, step_mrad, poses = [], [], [], [], []
    for _ in range(600):
        command = rng.uniform(-0.4, 0.4, 2)
        begin = physics.robot_pose()
        physics.set_control(command)
        for _ in range(substeps):
            physics.step()
            heights.append(abs(physics.robot_height()))
            tilts.append(physics.robot_tilt())
        wheels = np.clip(command, -C.MAX_WHEEL_SPEED, C.MAX_WHEEL_SPEED)[None]
        mm, mrad = _pose_error(physics.robot_pose(), arc_step(begin[None], wheels, C.AXLE, 0.1)[0])
        step_mm.append(mm)
        step_mrad.append(mrad)
        poses.append(physics.robot_pose())
    warnings = _warnings(physics) - before
    finite = bool(np.all(np.isfinite(physics.data.qpos)) and np.all(np.isfinite(physics.data.qvel)))
    return {
        "max_height_mm": max(heights) * 1e3,
        "max_tilt_mrad": max(tilts) * 1e3,
        "warnings": warnings,
        "step_vs_arc_mm": {"median": float(np.median(step_mm)), "max": float(max(step_mm))},
        "step_vs_arc_mrad": {"median": float(np.median(step_mrad)), "max": float(max(step_mrad))},
        "poses": np.array(poses).tolist(),  # per control step, for the comparison with 10
        "test_passes": bool(finite and not warnings and max(heights) < 0.003 and max(tilts) < 0.03),
    }


def motion() -> dict:
    """The motion checks at each setting, each drive's end pose against 10 substeps'."""
    from marxbot_mj.world.physics import Physics

    result = {}
    for k in SETTINGS:
        physics = Physics.load("poly", rangefinders=False, substeps=k)
        result[str(k)] = {"drives": _drives(physics), "station": _station(physics),
                          "random": _random(physics, k)}  # fmt: skip
    base = result[str(SETTINGS[0])]
    wander = np.array(base["random"]["poses"])
    for k in SETTINGS:
        this = result[str(k)]
        for name, drive in this["drives"].items():
            end = np.array(base["drives"][name]["final_pose"])
            drive["vs_10_mm"], drive["vs_10_mrad"] = _pose_error(np.array(drive["final_pose"]), end)
        poses = np.array(this["random"].pop("poses"))
        gaps = [_pose_error(p, q)[0] for p, q in zip(poses, wander, strict=True)]
        this["random"]["vs_10_after_1_s_mm"] = gaps[9]  # before the runs part ways
        checks = [*this["drives"].values(), *this["station"].values(), this["random"]]
        verdicts = [c["test_passes"] for c in checks if c["test_passes"] is not None]
        this["summary"] = {
            "checks_passed": sum(verdicts),
            "checks": len(verdicts),
            "max_vs_unicycle_mm": max(d["vs_unicycle_mm"] for d in this["drives"].values()),
            "max_vs_unicycle_mrad": max(d["vs_unicycle_mrad"] for d in this["drives"].values()),
            "max_vs_10_mm": max(d["vs_10_mm"] for d in this["drives"].values()),
            "max_vs_10_mrad": max(d["vs_10_mrad"] for d in this["drives"].values()),
            "max_from_face_mm": max(s["from_face_mm"] for s in this["station"].values()),
            "warnings": sum(c["warnings"] for c in checks),
        }
    return result


def _outcome(out: Path, summary: dict) -> dict:
    """What the issue asks of a run set: docking, strict, contact, median steps; and its rate."""
    from marxbot_mj.data.dataset import Dataset
    from marxbot_mj.metrics.closed_loop import closed_loop_metrics

    m = closed_loop_metrics(Dataset.open(out))
    return {
        "runs": m["runs"],
        "docking": m["success_docking"],  # 2 cm and 5 deg at the end of the run
        "strict": m["success_strict"],  # 1 mm and 0.5 deg at the end
        "strict_during_run": m["reached_strict_during_run"],
        "station_contact": m["station_contact_fraction"],
        "median_steps_to_goal": summary["steps_to_goal"]["median"],
        "control_steps_per_s": summary["control_steps_per_s"],
    }


def run_sets(args, tmp: Path) -> dict:
    """Task 1 expert in interleaved speed rounds (the first round's sets scored), Task 2 expert,
    the released controller, each at every setting."""
    from marxbot_mj.bench import _bare_replay_control_steps_per_s
    from marxbot_mj.episode.rules import EpisodeConfig
    from marxbot_mj.episode.runs import GenerateConfig
    from marxbot_mj.runner.generate import generate
    from training.stages.policy import NetworkPolicy

    def make(episode, runs, name, **kwargs):
        out = tmp / name
        summary = generate(GenerateConfig(episode, runs=runs, seed=args.seed), out,
                           threads=args.threads, progress=False, **kwargs)  # fmt: skip
        print(f"  {name}: {summary['wall_seconds']} s, reached {summary['reached_fraction']:.3f}")
        return out, summary

    task1, speed = {}, {str(k): {"generate": [], "bare": []} for k in SETTINGS}
    for r in range(args.rounds):  # alternate the order, so drift favours no setting
        for k in SETTINGS if r % 2 == 0 else SETTINGS[::-1]:
            episode = EpisodeConfig(task="fixed_goal", station="poly", substeps=k)
            out, summary = make(episode, args.runs, f"task1-{k}-round{r}")
            speed[str(k)]["generate"].append(summary["control_steps_per_s"])
            speed[str(k)]["bare"].append(_bare_replay_control_steps_per_s(str(out), args.threads))
            if r == 0:
                task1[str(k)] = _outcome(out, summary)
    task2, controller = {}, {}
    for k in SETTINGS:
        episode = EpisodeConfig(task="ring_goal", station="poly", expert="replanning", substeps=k)
        task2[str(k)] = _outcome(*make(episode, args.task2_runs, f"task2-{k}"))
    policy = NetworkPolicy.from_checkpoint(CONTROLLER)
    trained = policy.info["dataset"]
    for k in SETTINGS:
        # The episode its training data played, at its own station, with the physics changed.
        episode = EpisodeConfig(**{**trained["episode"], "task": trained["task"],
                                   "station": trained["station"], "substeps": k})  # fmt: skip
        out, summary = make(episode, args.controller_runs, f"controller-{k}",
                            policy=policy, policy_name=CONTROLLER)  # fmt: skip
        controller[str(k)] = _outcome(out, summary)
    return {"task1_expert": task1, "task2_expert": task2, "controller": controller,
            "speed": _speed(speed)}  # fmt: skip


def _speed(rates: dict) -> dict:
    """Medians over rounds; ratios to 10 substeps taken within each round."""
    base = rates[str(SETTINGS[0])]
    out = {}
    for k, r in rates.items():
        gen = [a / b for a, b in zip(r["generate"], base["generate"], strict=True)]
        bare = [a / b for a, b in zip(r["bare"], base["bare"], strict=True)]
        own = [a / b for a, b in zip(r["generate"], r["bare"], strict=True)]
        out[k] = {
            "generate_control_steps_per_s": statistics.median(r["generate"]),
            "bare_control_steps_per_s": statistics.median(r["bare"]),
            "generate_vs_10": statistics.median(gen),
            "bare_vs_10": statistics.median(bare),
            "generate_vs_bare": statistics.median(own),
            "rounds": r,
        }
    return out


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--runs", type=int, default=500, help="Task 1 expert runs (default 500)")
    parser.add_argument("--task2-runs", type=int, default=None, help="default: --runs")
    parser.add_argument("--controller-runs", type=int, default=None, help="default: --runs")
    parser.add_argument("--rounds", type=int, default=2, help="speed rounds (Task 1 expert)")
    parser.add_argument("--threads", type=int, default=0, help="0: all cores")
    parser.add_argument("--seed", type=int, default=SEED, help=f"default {SEED} (development)")
    parser.add_argument("--json", type=Path, default=None, metavar="OUT")
    args = parser.parse_args()
    args.task2_runs = args.task2_runs or args.runs
    args.controller_runs = args.controller_runs or args.runs
    if min(args.runs, args.task2_runs, args.controller_runs, args.rounds) < 1:
        parser.error("run counts and --rounds must be positive")
    from marxbot_mj.bench import machine
    from marxbot_mj.data.provenance import provenance

    started = time.perf_counter()
    print("motion checks ...")
    record = {
        # a tool, not the CLI: its own command line (provenance() would write 'marxbot-mj')
        "provenance": {**provenance(),
                       "command": shlex.join(["python", "tools/substeps_study.py", *sys.argv[1:]])},
        "machine": machine(),
        "seed": args.seed,
        "settings": list(SETTINGS),
        "threads": args.threads,
        "rounds": args.rounds,
        "controller": CONTROLLER,
        "motion": motion(),
    }  # fmt: skip
    print("run sets ...")
    with tempfile.TemporaryDirectory() as tmp:
        record.update(run_sets(args, Path(tmp)))
    record["wall_seconds"] = round(time.perf_counter() - started, 1)
    text = json.dumps(record, indent=2) + "\n"
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text)
    for key in ("task1_expert", "task2_expert", "controller", "speed"):
        print(key, json.dumps({k: {n: v for n, v in s.items() if n != "rounds"}
                               for k, s in record[key].items()}))  # fmt: skip
    print("motion", json.dumps({k: s["summary"] for k, s in record["motion"].items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
