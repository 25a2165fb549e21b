"""The MuJoCo Warp backend against the MuJoCo one, on Warp's CPU device (docs/WARP.md): the
same commands give the same poses and scans up to float32, and the expert's verdicts agree.

Skipped where the `gpu` extra (mujoco-warp, warp-lang) is not installed. The simulations are
marked slow: Warp compiles its kernels on first use (about 2 minutes on 2 cores, then cached on
disk; the module's backends share one process, so they compile once) and its CPU device runs
about 300 control steps/s, so they take ~65 s with the cache warm. CI installs the extra for
its slow pass (`.ci/run`).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco_warp")

from marxbot_mj.episode.rules import EpisodeConfig  # noqa: E402
from marxbot_mj.episode.runs import draw_runs  # noqa: E402
from marxbot_mj.runner.backend import Simulator, backend_class  # noqa: E402
from marxbot_mj.runner.batch import BatchRunner  # noqa: E402
from marxbot_mj.runner.mujoco_backend import MujocoBatchBackend  # noqa: E402
from marxbot_mj.runner.rollout import expert_commands  # noqa: E402
from marxbot_mj.runner.warp_backend import WarpBackend  # noqa: E402
from marxbot_mj.world import constants as C  # noqa: E402
from marxbot_mj.world.scene import build_model, build_static_model  # noqa: E402

DEVICE = "cpu"
WARP = Simulator("warp", DEVICE)
N, STEPS = 16, 50

# float32 against float64: a position of ~2 m is held to 2.4e-7 m (one float32 ulp), and 500
# substeps of contact dynamics (Newton, solved to the model's tolerance in either precision) add
# such roundings up; measured after 50 control steps: <= 2.4e-6 m and 2.7e-6 rad over 32 runs.
# The bounds allow ten times that, yet are 1000 times below the goal's 1 cm / 0.05 rad.
POSE_TOL_M, YAW_TOL = 2e-5, 2e-5
# Ray distances: float32 casts of <= ~4 m (1.7e-6 m measured from the same poses).
SCAN_TOL_M = 2e-5
# Rays whose colours may differ: those grazing an edge, where a float32 and a float64 cast may
# hit different geoms. Measured: none in 288 000 rays; allowed: 1 in 1000.
GRAZING_FRACTION = 1e-3


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


@pytest.fixture(scope="module")
def scene():
    config = EpisodeConfig()
    return (
        config,
        build_model(config.station, rangefinders=False),
        build_static_model(config.station),
    )


def test_registry_names_the_warp_backend():
    assert backend_class("warp") is WarpBackend
    assert backend_class("mujoco") is MujocoBatchBackend
    with pytest.raises(ValueError, match="unknown backend"):
        backend_class("nope")


@pytest.mark.slow
def test_open_loop_replay_agrees(scene):
    """The expert's commands of a MuJoCo-backend run, replayed open-loop on both backends
    from the same starts: poses, scans (from the same poses, and from each backend's own) and
    station contacts agree."""
    config, model, static = scene
    initial, goals = draw_runs(config.task, "uniform", 3, N)
    rows = np.arange(N)
    mj = MujocoBatchBackend(model, static, N, 1)
    commands = expert_commands(mj, config, initial, goals, STEPS)

    wb = WarpBackend(model, static, N, DEVICE)
    mj.reset(rows, initial)
    wb.reset(rows, initial)
    np.testing.assert_allclose(wb.poses(N), mj.poses(N), atol=1e-6)
    mismatched = rays = 0
    for command in commands:
        mj.step(rows, command)
        wb.step(rows, command)
        pm, pw = mj.poses(N), wb.poses(N)
        np.testing.assert_allclose(pw[:, :2], pm[:, :2], rtol=0, atol=POSE_TOL_M)
        assert np.max(np.abs(_wrap(pw[:, 2] - pm[:, 2]))) < YAW_TOL
        np.testing.assert_array_equal(wb.contacts(N), mj.contacts(N))
        dm, cm = mj.scan(rows, pm, config.colour_range)
        dw, cw = wb.scan(rows, pm, config.colour_range)
        assert dw.dtype == np.float32 and cw.dtype == np.uint8 and cw.shape == (N, C.SCAN_RAYS, 3)
        differ = np.any(cm != cw, axis=-1)
        mismatched, rays = mismatched + int(differ.sum()), rays + differ.size
        np.testing.assert_allclose(dw[~differ], dm[~differ], rtol=0, atol=SCAN_TOL_M)
        # From each backend's own poses (within POSE_TOL_M): distances move by as little.
        dw_own, _ = wb.scan(rows, pw, config.colour_range)
        close = ~differ & (np.abs(dw_own - dm) < 1e-3)
        assert close.mean() > 1 - GRAZING_FRACTION
    assert mismatched <= GRAZING_FRACTION * rays, f"{mismatched} of {rays} rays' colours differ"


@pytest.mark.slow
def test_partial_steps_and_resets_leave_other_rows_alone(scene):
    """`step(rows)` and `reset(rows)` touch only `rows`, as on the MuJoCo backend."""
    config, model, static = scene
    initial, _ = draw_runs(config.task, "uniform", 5, 3)
    rows = np.arange(3)
    mj, wb = MujocoBatchBackend(model, static, 3, 1), WarpBackend(model, static, 3, DEVICE)
    for backend in (mj, wb):
        backend.reset(rows, initial)
    # Commands within 0.1 m/s of the wheels' speeds: a larger jump saturates the motors'
    # forcerange, where the implicit integrator's actuator derivative switches off, a switch
    # that float32 and float64 may take at different substeps (docs/WARP.md).
    command = np.array([[0.1, 0.05], [0.05, 0.1]])
    for _ in range(5):
        for backend in (mj, wb):
            backend.step(np.array([0, 2]), command)
    np.testing.assert_allclose(wb.poses(3), mj.poses(3), atol=POSE_TOL_M)
    before = wb.poses(3)
    np.testing.assert_allclose(before[1], mj.poses(3)[1], atol=1e-6)  # row 1 never moved
    wb.reset(np.array([1]), initial[2:3])
    mj.reset(np.array([1]), initial[2:3])
    after = wb.poses(3)
    np.testing.assert_array_equal(after[[0, 2]], before[[0, 2]])
    for backend in (mj, wb):
        backend.step(rows, np.vstack([command, command[:1]]))
    np.testing.assert_allclose(wb.poses(3), mj.poses(3), atol=POSE_TOL_M)


@pytest.mark.slow
def test_closed_loop_verdicts_agree(scene):
    """The expert closed-loop on both backends, through `BatchRunner.run` (continuous batching
    on one lane): every run's success verdict, and its length within a few steps, agree."""
    config, _, _ = scene
    runs = 128  # ~40 s on the CPU device (it steps all worlds at once: 32 take nearly as long)
    initial, goals = draw_runs(config.task, "uniform", 8, runs)
    cpu = {r: res for r, _, res in BatchRunner(config, runs, threads=1).run(initial, goals)}
    runner = BatchRunner(config, runs, simulator=WARP)
    assert len(runner.lanes) == 1 and runner.record()["device"] == DEVICE
    warp = {r: res for r, _, res in runner.run(initial, goals)}
    assert sorted(warp) == list(range(runs))
    assert [warp[r]["reached"] for r in range(runs)] == [cpu[r]["reached"] for r in range(runs)]
    assert sum(cpu[r]["reached"] for r in range(runs)) > runs // 2  # the comparison has teeth
    lengths = np.array([[cpu[r]["length"], warp[r]["length"]] for r in range(runs)])
    assert np.max(np.abs(lengths[:, 0] - lengths[:, 1])) <= 2  # measured: 0


@pytest.mark.slow
def test_generate_on_warp_records_it_and_never_resumes_on_another_backend(tmp_path):
    """`generate(..., simulator=warp)`: the dataset says which backend and device made it (and
    the packages' versions), its runs end as the MuJoCo backend's do, and neither backend
    resumes the other's dataset."""
    from marxbot_mj.data.dataset import Dataset, DatasetError
    from marxbot_mj.episode.runs import GenerateConfig
    from marxbot_mj.runner.generate import generate

    config = GenerateConfig(EpisodeConfig(station="poly"), runs=12, seed=3)
    generate(config, tmp_path / "warp", threads=1, simulator=WARP, progress=False)
    generate(config, tmp_path / "mujoco", threads=1, progress=False)
    warp, mujoco = Dataset.open(tmp_path / "warp"), Dataset.open(tmp_path / "mujoco")
    assert warp.simulation["backend"] == "warp" and warp.simulation["device"] == DEVICE
    assert {"mujoco-warp", "warp-lang"} <= set(warp.simulation)
    assert mujoco.simulation == {"backend": "mujoco", "device": "cpu"}
    assert warp.identity != mujoco.identity  # other bits: never taken for the same runs
    assert list(warp.runs["reached"]) == list(mujoco.runs["reached"])
    np.testing.assert_allclose(warp.runs["final_pose"], mujoco.runs["final_pose"], atol=1e-4)
    with pytest.raises(DatasetError, match="simulated on the warp backend"):
        generate(config, tmp_path / "warp", threads=1, progress=False)
    with pytest.raises(DatasetError, match="simulated on the mujoco backend"):
        generate(config, tmp_path / "mujoco", threads=1, simulator=WARP, progress=False)


@pytest.mark.slow
def test_a_released_controller_drives_alike_on_both_backends(tmp_path):
    """Closed loop through `evaluate` (the network on the CPU beside Warp's CPU device): the
    same verdicts run by run, final poses within a millimetre, and metrics.json names the
    backend."""
    from marxbot_mj.data.dataset import Dataset
    from training.stages.config import EvaluateConfig
    from training.stages.evaluate import evaluate

    config = EvaluateConfig(runs=24, seed=31, demos=False, figures=False, rerun=False)
    warp = evaluate("models/task1-poly", tmp_path / "warp", config, threads=1, simulator=WARP)
    mujoco = evaluate("models/task1-poly", tmp_path / "mujoco", config, threads=1)
    assert warp["simulation"]["backend"] == "warp" and mujoco["simulation"]["backend"] == "mujoco"
    a, b = (Dataset.open(tmp_path / w / "learned") for w in ("warp", "mujoco"))
    assert list(a.runs["reached"]) == list(b.runs["reached"])
    assert a.runs["reached"].mean() > 0.5  # the comparison has teeth
    np.testing.assert_allclose(a.runs["final_pose"][:, :2], b.runs["final_pose"][:, :2], atol=1e-3)


@pytest.mark.slow
def test_the_vector_env_steps_alike_on_warp():
    """`DockingVectorEnv(backend="warp")`: the same observations as on MuJoCo's backend, to
    float32 tolerance, over a few steps of the same actions."""
    from marxbot_mj.gym.vector import DockingVectorEnv

    envs = [
        DockingVectorEnv(4, station="poly", threads=1, **kw)
        for kw in ({}, {"backend": "warp", "backend_device": DEVICE})
    ]
    obs = [env.reset(seed=5)[0] for env in envs]
    action = np.tile([[0.1, 0.05]], (4, 1)).astype(np.float32)
    for _ in range(10):
        obs = [env.step(action)[0] for env in envs]
    mj, wp_ = obs
    close = np.abs(wp_["scan_distance"] - mj["scan_distance"]) < 1e-3
    assert close.mean() > 1 - GRAZING_FRACTION
