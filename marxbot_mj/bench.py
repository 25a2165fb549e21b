"""Speed benchmarks that print figures: `marxbot-mj bench physics` and `bench generate`.

Ratios are measured within one run (ours vs bare MuJoCo stepping of the same scene), since the
machines here are noisy; absolute figures are for the record in docs/BENCHMARKS.md.
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from typing import Any

import mujoco
import mujoco.batch
import numpy as np

from marxbot_mj import constants as C


def machine() -> dict[str, Any]:
    return {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
    }


def _rate(fn, min_seconds: float = 1.0) -> float:
    """Calls per second of fn(), repeated for at least min_seconds after one warm-up call."""
    fn()
    calls, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < min_seconds:
        fn()
        calls += 1
    return calls / elapsed


def bench_physics(seconds: float = 2.0) -> dict[str, Any]:
    """Bare mj_step of the scene, scans per second, dm_env control steps per second (1 thread)."""
    import marxbot_mj
    from marxbot_mj.model import build_model
    from marxbot_mj.physics import Physics

    result: dict[str, Any] = {"machine": machine()}
    for label, rangefinders in (
        ("mj_step_per_s", False),
        ("mj_step_with_rangefinders_per_s", True),
    ):
        model = build_model("poly", rangefinders=rangefinders)
        data = mujoco.MjData(model)
        data.qpos[:2] = (1.0, 0.5)
        data.ctrl[:] = (0.2, 0.25)
        result[label] = round(_rate(lambda m=model, d=data: mujoco.mj_step(m, d), seconds))
    result["timestep_s"] = model.opt.timestep
    physics = Physics.load("poly")
    physics.set_robot_pose(0.8, 0.1, 3.0)
    result["scans_per_s"] = round(_rate(physics.scan, seconds))
    env = marxbot_mj.load("fixed_goal", station="poly", seed=0)
    env.reset()
    action = np.array([0.1, 0.12])

    def control_step() -> None:
        if env.step(action).last():
            env.reset()

    result["dm_env_control_steps_per_s"] = round(_rate(control_step, seconds))
    substeps = round(C.CONTROL_TIMESTEP / result["timestep_s"])
    result["bare_control_steps_per_s"] = round(result["mj_step_per_s"] / substeps)
    print(
        f"bare mj_step: {result['mj_step_per_s']:,}/s (dt {result['timestep_s']} s, "
        f"{substeps} per control step = {result['bare_control_steps_per_s']:,} control steps/s); "
        f"with the 180 MJCF rangefinders: {result['mj_step_with_rangefinders_per_s']:,}/s\n"
        f"scan (180 rays, mj_multiRay + colours): {result['scans_per_s']:,}/s\n"
        f"dm_env control steps (scan every step): {result['dm_env_control_steps_per_s']:,}/s"
    )
    return result


def _bare_replay_control_steps_per_s(dataset_dir: str, threads: int) -> float:
    """Control steps/s of bare batched mj_step doing exactly the generation's physics: every run
    restarted from its initial pose and driven by its recorded wheel commands, all runs at once
    (the batch never drains before the end), same threads, no scans, expert, policy or writes."""
    from marxbot_mj.dataset import Dataset
    from marxbot_mj.generate import GenerateConfig, make_runner

    ds = Dataset.open(dataset_dir)
    runner = make_runner(GenerateConfig(runs=ds.num_runs), threads, slots=ds.num_runs)
    commands = ds.steps(keys=["applied_command"])["applied_command"].astype(np.float64)
    starts = np.concatenate([[0], ds.episode_ends[:-1]])
    lengths = ds.episode_ends - starts
    substeps = round(C.CONTROL_TIMESTEP / runner.model.opt.timestep)
    stepping = 0.0
    for first in range(0, ds.num_runs, runner.capacity):
        runs = np.arange(first, min(first + runner.capacity, ds.num_runs))
        slots = np.arange(len(runs))
        runner._start(slots, ds.runs["initial_pose"][runs])
        for t in range(int(lengths[runs].max())):
            active = lengths[runs] > t
            rows = slots[active]
            runner.ctrl[rows] = commands[starts[runs[active]] + t]
            begin = time.perf_counter()
            runner.batch.step(rows, nstep=substeps)
            stepping += time.perf_counter() - begin
    return float(lengths.sum()) / stepping


def bench_generate(runs: int = 2000, threads: int = 0) -> dict[str, Any]:
    """Task 1 dataset generation (expert, scans, dataset writing) vs bare batched physics."""
    from marxbot_mj.generate import GenerateConfig, generate

    config = GenerateConfig(runs=runs)
    with tempfile.TemporaryDirectory() as out:
        summary = generate(config, out, threads=threads, progress=False)
        bare = _bare_replay_control_steps_per_s(out, threads)
    ours = summary["control_steps_per_s"]
    result = {
        "machine": machine(),
        "runs": runs,
        "threads": threads or os.cpu_count(),
        "samples": summary["samples"],
        "wall_seconds": summary["wall_seconds"],
        "control_steps_per_s": ours,
        "sim_seconds_per_wall_second": round(ours * C.CONTROL_TIMESTEP, 1),
        "bare_physics_control_steps_per_s": round(bare),
        "ratio_to_bare_physics": round(ours / bare, 3),
        "reached_fraction": summary["reached_fraction"],
    }
    print(
        f"generate {runs} Task 1 runs ({result['samples']:,} samples) in "
        f"{result['wall_seconds']} s "
        f"on {result['threads']} threads: {ours:,.0f} control steps/s "
        f"({result['sim_seconds_per_wall_second']} simulated s per wall s)\n"
        f"bare batched mj_step replaying the same runs' commands: {bare:,.0f} control steps/s "
        "-> ratio "
        f"{result['ratio_to_bare_physics']:.2f}"
    )
    return result
