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

from marxbot_mj.data.provenance import cpu_name
from marxbot_mj.runner.backend import Simulator
from marxbot_mj.world import constants as C


def machine() -> dict[str, Any]:
    """What a benchmark ran on, for its JSON."""
    return {
        "cpu": cpu_name(),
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


def _interleaved_rates(fns: dict[str, Any], seconds: float, rounds: int) -> dict[str, list[float]]:
    """Calls per second of each of `fns`, `rounds` times over, taking turns (seconds / rounds
    each a round): every round measures them all on the machine as it then is, so that ratios
    between them can be taken per round (this machine's speed drifts by 15 % within a minute)."""
    rates: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            rates[name].append(_rate(fn, seconds / rounds))
    return rates


def bench_physics(seconds: float = 2.0, rounds: int = 5) -> dict[str, Any]:
    """Bare mj_step of the scene, scans per second, dm_env control steps per second (1 thread).

    The dm_env control steps and bare mj_step take turns in `rounds` rounds; each rate reported
    is the median round's, and `dm_env_ratio_to_bare` the median of the rounds' ratios."""
    import marxbot_mj
    from marxbot_mj.world.physics import Physics
    from marxbot_mj.world.scene import build_model

    result: dict[str, Any] = {"machine": machine()}
    model = build_model("poly", rangefinders=True)
    data = mujoco.MjData(model)
    data.qpos[:2] = (1.0, 0.5)
    data.ctrl[:] = (0.2, 0.25)
    result["timestep_s"] = model.opt.timestep
    substeps = round(C.CONTROL_TIMESTEP / result["timestep_s"])
    result["mj_step_with_rangefinders_per_s"] = round(
        _rate(lambda: mujoco.mj_step(model, data), seconds)
    )
    physics = Physics.load("poly")
    physics.set_robot_pose(0.8, 0.1, 3.0)
    result["scans_per_s"] = round(_rate(physics.scan, seconds))

    bare_model = build_model("poly", rangefinders=False)
    bare = mujoco.MjData(bare_model)
    bare.qpos[:2] = (1.0, 0.5)
    bare.ctrl[:] = (0.2, 0.25)
    action = np.array([0.1, 0.12])
    plain, labelled = (marxbot_mj.load("fixed_goal", station="poly", seed=0) for _ in range(2))
    plain.reset()
    labelled.reset()

    def control_step() -> None:
        if plain.step(action).last():
            plain.reset()

    def labelled_step() -> None:  # as the Gymnasium env steps: the expert's label every step
        labelled.task.expert_action(labelled.physics)
        if labelled.step(action).last():
            labelled.reset()

    rates = _interleaved_rates(
        {
            "bare": lambda: mujoco.mj_step(bare_model, bare),
            "dm_env": control_step,
            "labelled": labelled_step,
        },
        seconds,
        rounds,
    )
    bare_control = np.array(rates["bare"]) / substeps
    result["mj_step_per_s"] = round(float(np.median(rates["bare"])))
    result["bare_control_steps_per_s"] = round(float(np.median(bare_control)))
    result["dm_env_control_steps_per_s"] = round(float(np.median(rates["dm_env"])))
    result["dm_env_control_steps_with_expert_per_s"] = round(float(np.median(rates["labelled"])))
    ratios = np.array(rates["dm_env"]) / bare_control
    result["dm_env_ratio_to_bare"] = round(float(np.median(ratios)), 3)
    result["dm_env_ratios"] = [round(float(r), 3) for r in ratios]
    result["dm_env_with_expert_ratio_to_bare"] = round(
        float(np.median(np.array(rates["labelled"]) / bare_control)), 3
    )
    print(
        f"bare mj_step: {result['mj_step_per_s']:,}/s (dt {result['timestep_s']} s, "
        f"{substeps} per control step = {result['bare_control_steps_per_s']:,} control steps/s); "
        f"with the 180 MJCF rangefinders: {result['mj_step_with_rangefinders_per_s']:,}/s\n"
        f"scan (180 rays, mj_multiRay + colours): {result['scans_per_s']:,}/s\n"
        f"dm_env control steps (scan every step): {result['dm_env_control_steps_per_s']:,}/s "
        f"-> ratio to bare {result['dm_env_ratio_to_bare']:.3f} "
        f"(median of {rounds} rounds: {result['dm_env_ratios']})\n"
        f"the same asking the expert's label every step (as the Gymnasium env does): "
        f"{result['dm_env_control_steps_with_expert_per_s']:,}/s "
        f"-> ratio {result['dm_env_with_expert_ratio_to_bare']:.3f}"
    )
    return result


def _bare_replay_control_steps_per_s(
    dataset_dir: str, threads: int, simulator: Simulator | None = None
) -> float:
    """Control steps/s of bare batched stepping doing exactly the generation's physics on the
    same backend: every run restarted from its initial pose and driven by its recorded wheel
    commands, all runs at once in one batch on all `threads` (the batch never drains before the
    end); no scans, expert, policy or writes."""
    from marxbot_mj.data.dataset import Dataset
    from marxbot_mj.world.scene import build_model, build_static_model

    ds = Dataset.open(dataset_dir)
    station = ds.config["station"]
    if ds.config.get("station_scale", 1.0) != 1.0 or ds.config.get("distractors", 0):
        raise ValueError(  # the bare model holds the reference station and no distractors
            f"{dataset_dir} was played with a station variant (scale, distractors): bare replay "
            "builds the reference world only; bench datasets of the default episode"
        )
    model = build_model(station, rangefinders=False, substeps=ds.config.get("substeps", C.SUBSTEPS))
    simulator = simulator or Simulator()
    backend = simulator.single(model, build_static_model(station), ds.num_runs, threads)
    commands = ds.steps(keys=["applied_command"])["applied_command"].astype(np.float64)
    starts = np.concatenate([[0], ds.episode_ends[:-1]])
    lengths = ds.episode_ends - starts
    slots = np.arange(ds.num_runs)
    backend.reset(slots, ds.runs["initial_pose"])
    stepping = 0.0
    for t in range(int(lengths.max())):
        rows = slots[lengths > t]
        command = commands[starts[rows] + t]
        begin = time.perf_counter()
        backend.step(rows, command)
        stepping += time.perf_counter() - begin
    return float(lengths.sum()) / stepping


def _generate_round(config, threads: int, simulator: Simulator) -> tuple[dict, float, dict]:
    """One round: the dataset generated on `simulator`, then its bare replay on it."""
    from marxbot_mj.data.dataset import Dataset
    from marxbot_mj.runner.generate import generate

    with tempfile.TemporaryDirectory() as out:
        summary = generate(config, out, threads=threads, progress=False, simulator=simulator)
        bare = _bare_replay_control_steps_per_s(out, threads, simulator)
        simulation = Dataset.open(out).simulation
    return summary, bare, simulation


def bench_generate(
    runs: int = 2000,
    threads: int = 0,
    repeat: int = 3,
    expert: str | None = None,
    simulator: Simulator | None = None,
) -> dict[str, Any]:
    """Task 1 dataset generation (expert, scans, dataset writing) vs bare batched physics on the
    same backend, with the default expert or `expert`; on another backend than MuJoCo's, the
    MuJoCo backend's generation of the same runs too, in the same round.

    Each of `repeat` rounds generates the dataset, then replays its commands through bare
    stepping; the ratio is taken per round, so both sides of one ratio see the same machine,
    and the median round is reported (this machine's speed drifts by 15 % within a minute).
    Kernel compilation (Warp) happens while the runner is built, in the setup, which the
    control steps/s leave out; `setup_seconds` reports it.
    """
    from marxbot_mj.episode.rules import EpisodeConfig
    from marxbot_mj.runner.generate import GenerateConfig

    if repeat < 1:
        raise ValueError(f"repeat must be a positive integer, got {repeat}")
    simulator = simulator or Simulator()
    episode = EpisodeConfig() if expert is None else EpisodeConfig(expert=expert)
    config = GenerateConfig(episode, runs=runs)
    other = simulator != Simulator()  # then MuJoCo's generation beside it
    rounds = []
    for _ in range(repeat):
        summary, bare, simulation = _generate_round(config, threads, simulator)
        mujoco = _generate_round(config, threads, Simulator())[0] if other else None
        rounds.append((summary["control_steps_per_s"] / bare, summary, bare, mujoco))
        print(
            f"  round {len(rounds)}: {summary['control_steps_per_s']:,.0f} vs bare {bare:,.0f} "
            f"control steps/s -> {rounds[-1][0]:.3f} ({summary['wall_seconds']} s in all)"
            + (f"; mujoco backend {mujoco['control_steps_per_s']:,.0f}" if other else "")
        )
    ratio, summary, bare, mujoco = sorted(rounds, key=lambda r: r[0])[(repeat - 1) // 2]
    ours = summary["control_steps_per_s"]
    result = {
        "machine": machine(),
        "simulation": simulation,
        "runs": runs,
        "expert": episode.expert,
        "threads": threads or os.cpu_count(),
        "samples": summary["samples"],
        "wall_seconds": summary["wall_seconds"],
        "setup_seconds": summary["setup_seconds"],
        "control_steps_per_s": ours,
        "sim_seconds_per_wall_second": round(ours * C.CONTROL_TIMESTEP, 1),
        "bare_physics_control_steps_per_s": round(bare),
        "ratio_to_bare_physics": round(ratio, 3),
        "ratios": [round(r[0], 3) for r in rounds],
        "reached_fraction": summary["reached_fraction"],
    }
    if mujoco is not None:
        result["mujoco_backend_control_steps_per_s"] = mujoco["control_steps_per_s"]
        result["ratio_to_mujoco_backend"] = round(ours / mujoco["control_steps_per_s"], 3)
    print(
        f"generate {runs} Task 1 runs ({episode.expert} expert, {result['samples']:,} samples) in "
        f"{result['wall_seconds']} s ({result['setup_seconds']} s of setup) on the "
        f"{simulator.backend} backend ({simulation['device']}, {result['threads']} threads): "
        f"{ours:,.0f} control steps/s ({result['sim_seconds_per_wall_second']} simulated s per "
        f"wall s)\nbare stepping on the same backend replaying the same runs' commands: "
        f"{bare:,.0f} control steps/s -> ratio {ratio:.2f} (median of {repeat} rounds: "
        f"{result['ratios']})"
        + (
            f"\nthe mujoco backend on the same runs: {mujoco['control_steps_per_s']:,.0f} "
            f"control steps/s -> {result['ratio_to_mujoco_backend']:.3f} of it"
            if mujoco
            else ""
        )
    )
    return result


def bench_vector(
    envs: int = 64, episodes: int = 3, threads: int = 0, repeat: int = 3
) -> dict[str, Any]:
    """The Gymnasium vector env (`marxbot_mj.gym`, `envs` robots, Task 1, polychrome station)
    against the batch runner's own continuous-batching `run()` with the same slots, episode and
    driver (the expert), in one process.

    Each round first lets `run()` play `episodes` x `envs` runs, then steps the vector env with
    the expert's action from its info until it has simulated as many control steps; the ratio of
    their control steps/s is taken per round and the median round is reported. A control step
    counts once per robot simulated: the vector env's autoreset steps simulate nothing for the
    env that restarts, so they are left out (`vector_env_steps_per_s` counts them too).
    """
    from marxbot_mj.episode.rules import EpisodeConfig
    from marxbot_mj.episode.runs import draw_runs
    from marxbot_mj.gym.vector import DockingVectorEnv
    from marxbot_mj.runner.batch import BatchRunner

    for name, value in (("envs", envs), ("episodes", episodes), ("repeat", repeat)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    config = EpisodeConfig(station="poly")
    rounds = []
    for k in range(repeat):
        initial, goals = draw_runs(config.task, "uniform", k, episodes * envs)
        runner = BatchRunner(config, envs, threads)
        begin = time.perf_counter()
        target = sum(result["length"] for _, _, result in runner.run(initial, goals, seed=k))
        runner_rate = target / (time.perf_counter() - begin)
        del runner
        vec = DockingVectorEnv(envs, config.task, station=config.station, threads=threads)
        _, info = vec.reset(seed=k)
        simulated = calls = 0
        restarting = np.zeros(envs, bool)
        begin = time.perf_counter()
        while simulated < target:
            _, _, terminated, truncated, info = vec.step(info["expert_action"])
            simulated += envs - int(restarting.sum())
            restarting = terminated | truncated
            calls += 1
        elapsed = time.perf_counter() - begin
        vec.close()
        rounds.append(
            {
                "ratio": simulated / elapsed / runner_rate,
                "vector": simulated / elapsed,
                "vector_env_steps": calls * envs / elapsed,
                "runner": runner_rate,
            }
        )
        print(
            f"  round {k + 1}: vector env {simulated / elapsed:,.0f} vs runner run() "
            f"{runner_rate:,.0f} control steps/s -> {rounds[-1]['ratio']:.3f}"
        )
    median = sorted(rounds, key=lambda r: r["ratio"])[(repeat - 1) // 2]
    result = {
        "machine": machine(),
        "envs": envs,
        "episodes_per_env": episodes,
        "threads": threads or os.cpu_count(),
        "vector_control_steps_per_s": round(median["vector"]),
        "vector_env_steps_per_s": round(median["vector_env_steps"]),
        "runner_run_control_steps_per_s": round(median["runner"]),
        "ratio_to_runner": round(median["ratio"], 3),
        "ratios": [round(r["ratio"], 3) for r in rounds],
    }
    print(
        f"vector env, {envs} envs on {result['threads']} threads: "
        f"{median['vector']:,.0f} control steps/s; the batch runner's run() with the same "
        f"{envs} slots: {median['runner']:,.0f} -> ratio {median['ratio']:.2f} "
        f"(median of {repeat} rounds: {result['ratios']})"
    )
    return result
