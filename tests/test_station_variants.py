"""Station variants and distractors (world/variants.py, episode/variants.py): each changes what
the scanner sees the way it says, per run and reproducibly, bad values are refused with the
rule, and the expert still docks among them."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

import marxbot_mj
from marxbot_mj.episode import rules as E
from marxbot_mj.episode import variants as V
from marxbot_mj.episode.runs import draw_runs
from marxbot_mj.runner.batch import BatchRunner
from marxbot_mj.runner.mujoco_backend import MujocoBatchBackend
from marxbot_mj.runner.rollout import Rollout
from marxbot_mj.world import constants as C
from marxbot_mj.world import variants as W
from marxbot_mj.world.scanner import MISS, Scanner, geom_colours, ray_directions
from marxbot_mj.world.scene import build_model, build_static_model


def _play(config: E.EpisodeConfig, runs: int, seed: int, capacity: int, threads: int = 1):
    initial, goals = draw_runs(
        config.task, "uniform", seed, runs, radius=config.start_radius,
        station_scale=config.station_scale,
    )  # fmt: skip
    runner = BatchRunner(config, capacity=capacity, threads=threads)
    played = {run: (steps, result) for run, steps, result in runner.run(initial, goals, seed=seed)}
    return played, initial, goals


@pytest.mark.parametrize("scale", [0.9, 1.1])
def test_a_scaled_station_scales_every_range_to_it(scale):
    # The world scaled by s about the origin: a scan from s * p reads s times the scan from p.
    reference, scaled = (
        Scanner(build_static_model("poly")),
        Scanner(build_static_model("poly", variant=W.Variant(scale=scale))),
    )
    poses = np.array([[0.9, 0.3, 2.5], [-0.6, -0.5, 0.4], [0.5, 0.0, math.pi], [0.0, 0.7, -1.2]])
    heights = np.zeros(len(poses))
    d_ref, c_ref = reference.scan(poses, heights)
    d, c = scaled.scan(poses * [scale, scale, 1], heights)
    hit = (d_ref < C.SCAN_RANGE) & (d_ref * scale < C.SCAN_RANGE - 1e-3)
    assert hit.sum() > 60
    np.testing.assert_allclose(d[hit], d_ref[hit] * scale, atol=2e-6)
    np.testing.assert_array_equal(c[hit], c_ref[hit])
    model = build_model("poly", rangefinders=False, variant=W.Variant(scale=scale))
    assert W.scale_of(model) == scale and W.scale_of(build_model("poly")) == 1.0


def test_palettes_repaint_the_station_hits_only():
    for station in ("poly", "mono"):
        reference = W.palette_colours(station, "reference")
        static = build_static_model(station)
        ids = [static.geom(name).id for name in C.STATION_GEOMS]
        np.testing.assert_array_equal(geom_colours(static)[ids], reference)
        other = np.array([10, 200, 90], np.uint8)
        colour = np.tile(MISS, (1, C.SCAN_RAYS, 1))
        colour[0, :30], colour[0, 30:60], colour[0, 60:90] = reference
        colour[0, 90:100] = other
        distance = np.where((colour != MISS).any(-1), 0.7, C.SCAN_RANGE).astype(np.float32)
        for palette in ("darker", "lighter", "swapped"):
            config = E.EpisodeConfig(station=station, station_palette=palette)
            noise = E.run_noise(config, 0, 0)
            d, c = E.see_variants(distance, colour, np.zeros((1, 3)), np.array([0]), config,
                                  [noise])  # fmt: skip
            painted = W.palette_colours(station, palette)
            np.testing.assert_array_equal(d, distance)
            for j in range(3):
                np.testing.assert_array_equal(c[0, 30 * j : 30 * (j + 1)], painted[[j] * 30])
            np.testing.assert_array_equal(c[0, 90:], colour[0, 90:])  # others and misses
    poly, mono = (W.palette_colours(s, "reference") for s in ("poly", "mono"))
    np.testing.assert_array_equal(W.palette_colours("poly", "swapped"), poly[[1, 2, 0]])
    np.testing.assert_array_equal(W.palette_colours("mono", "swapped")[0], mono[0, [1, 2, 0]])
    np.testing.assert_array_equal(W.palette_colours("mono", "darker"), np.round(mono * 0.8))
    drawn = [V.run_palette("poly", "random", 5, run) for run in range(12)]
    again = [V.run_palette("poly", "random", 5, run) for run in range(12)]
    assert all(a is b or np.array_equal(a, b) for a, b in zip(drawn, again, strict=True))
    assert len({None if p is None else p.tobytes() for p in drawn}) == 4  # all four drawn


def test_the_dm_env_task_shows_the_palette_on_the_runners_scans():
    plain = marxbot_mj.load("fixed_goal", station="poly", seed=3, max_steps=3)
    swapped = marxbot_mj.load("fixed_goal", station="poly", seed=3, max_steps=3,
                              station_palette="swapped")  # fmt: skip
    reference, painted = (W.palette_colours("poly", p) for p in ("reference", "swapped"))
    seen = np.zeros(3, bool)
    for _ in range(6):  # six episodes' first scans
        a, b = plain.reset().observation, swapped.reset().observation
        np.testing.assert_array_equal(a["scan_distance"], b["scan_distance"])
        for j in range(3):
            rays = (a["scan_colour"] == reference[j]).all(-1)
            seen[j] |= rays.any()
            assert (b["scan_colour"][rays] == painted[j]).all()
        others = ~(a["scan_colour"][:, None] == reference[None]).all(-1).any(-1)
        np.testing.assert_array_equal(b["scan_colour"][others], a["scan_colour"][others])
    assert seen.all()


def _on_surface(point: np.ndarray, layout: V.Layout) -> float:
    """m from `point` to the nearest placed distractor's outline."""
    best = np.inf
    for kind, centre, yaw in zip(layout.kinds, layout.centres, layout.yaws, strict=True):
        if kind < 0:
            continue
        shape = W.KINDS[kind]
        rel = point - centre
        if shape.shape == "cylinder":
            best = min(best, abs(np.hypot(*rel) - shape.half[0]))
            continue
        c, s = math.cos(yaw), math.sin(yaw)
        local = np.abs([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]]) - shape.half[:2]
        best = min(best, np.hypot(*np.maximum(local, 0)) + min(max(local), 0))
    return best


def test_distractors_appear_at_their_placement_per_run_whatever_the_batch():
    config = E.EpisodeConfig(station="poly", distractors=3, max_steps=30)
    played, initial, goals = _play(config, runs=5, seed=8, capacity=5, threads=2)
    again, _, _ = _play(config, runs=5, seed=8, capacity=2)
    plain, _, _ = _play(E.EpisodeConfig(station="poly", max_steps=30), runs=5, seed=8, capacity=5)
    shown = 0
    for run, (steps, _) in played.items():
        np.testing.assert_array_equal(steps["scan_distance"], again[run][0]["scan_distance"])
        np.testing.assert_array_equal(steps["scan_colour"], again[run][0]["scan_colour"])
        # the expert drives as if they were not there (they are off its path)
        np.testing.assert_array_equal(steps["robot_pose"], plain[run][0]["robot_pose"])
        layout = E.run_noise(config, 8, run, initial[run], goals[run]).layout
        assert (layout.kinds >= 0).all()
        pose = steps["robot_pose"][0]
        d, c = steps["scan_distance"][0], steps["scan_colour"][0]
        theirs = (c[:, None] == layout.colours[None]).all(-1).any(-1) & (d < C.SCAN_RANGE)
        station = (c[:, None] == W.palette_colours("poly", "reference")).all(-1).any(-1)
        theirs &= ~station  # a decoy wears a station colour: matched below by the changed rays
        changed = d != plain[run][0]["scan_distance"][0]
        rays = ray_directions(pose[2])[:, :2]
        for i in np.flatnonzero(theirs | changed):
            if d[i] < C.SCAN_RANGE:
                assert _on_surface(pose[:2] + d[i] * rays[i], layout) < 1e-6
        shown += changed.sum()
    assert shown > 20


def test_the_robot_meets_a_distractor_and_the_station_contact_ignores_it():
    model = build_model("mono", rangefinders=False, variant=W.Variant(distractors=1))
    backend = MujocoBatchBackend(model, build_static_model("mono"), 1, 1)
    ids = W.mocap_ids(model, 1)
    layout = V.Layout(np.array([0]), np.array([[2.0, 0.0]]), np.zeros(1),
                      np.zeros((1, 3), np.uint8))  # fmt: skip
    backend.reset(np.array([0]), np.array([[1.5, 0.0, 0.0]]))  # facing the crate, 0.42 m on
    backend.place(np.array([0]), *(a[None] for a in V.mocap_poses(layout, ids, model.nmocap)))
    touched = False
    for _ in range(30):
        backend.step(np.array([0]), np.array([[0.2, 0.2]]))
        touched |= backend.contacts(1)[0]
    x = backend.poses(1)[0, 0]
    assert x < 2.0 - W.KINDS[0].half[0] - C.ROBOT_RADIUS + 0.01 and x > 1.75  # stopped by it
    assert not touched  # not the station


@pytest.mark.parametrize(
    ("episode", "runs"),
    [
        ({"station": "poly", "distractors": 4}, 16),
        ({"station": "mono", "distractors": 3, "station_scale": 1.1}, 12),
        ({"task": "ring_goal", "station": "poly", "distractors": 3}, 12),
        ({"station": "mono", "station_scale": 0.9, "station_palette": "random"}, 12),
    ],
)
def test_the_expert_docks_among_distractors_and_on_scaled_stations(episode, runs):
    config = E.EpisodeConfig(**episode)
    played, _, _ = _play(config, runs=runs, seed=21, capacity=runs, threads=2)
    assert all(result["reached"] for _, result in played.values())
    assert not any(steps["station_contact"].any() for steps, _ in played.values())


def test_variants_are_recorded_and_bad_ones_refused_with_the_rule():
    config = E.EpisodeConfig(station_scale=1.1, station_palette="darker", distractors=2)
    recorded = config.to_dict()
    assert (recorded["station_scale"], recorded["station_palette"], recorded["distractors"]) == (
        1.1, "darker", 2)  # fmt: skip
    assert "distractors" not in E.EpisodeConfig().to_dict()
    with pytest.raises(ValueError, match=r"station_scale must be a factor .* in \[0.9, 1.1\]"):
        E.EpisodeConfig(station_scale=1.3)
    with pytest.raises(ValueError, match=r"distractors must be a number of objects in \[0, 6\]"):
        E.EpisodeConfig(distractors=7)
    with pytest.raises(ValueError, match="unknown palette 'pink': choose one of reference"):
        E.EpisodeConfig(station_palette="pink")
    with pytest.raises(ValueError, match="station scale must be a factor in"):
        W.Variant(scale=2.0)
    plain = build_model("poly", rangefinders=False)
    backend = MujocoBatchBackend(plain, build_static_model("poly"), 1, 1)
    with pytest.raises(ValueError, match="build it with scene.build_model"):
        Rollout(backend, E.EpisodeConfig(station="poly", station_scale=1.1))
    with pytest.raises(ValueError, match="build it for the episode's variant"):
        Rollout(backend, E.EpisodeConfig(station="poly", distractors=1))

    class NoMocap:  # a backend that cannot place bodies per run (as the Warp one)
        model, capacity = plain, 1

    with pytest.raises(ValueError, match="cannot place distractors per run"):
        Rollout(NoMocap(), E.EpisodeConfig(station="poly", distractors=1))
    assert mujoco.mj_name2id(plain, mujoco.mjtObj.mjOBJ_BODY, W.body_name(0, 0)) < 0


def test_the_gym_envs_honour_the_variants():
    import gymnasium

    import marxbot_mj.gym  # noqa: F401  (registers the ids)

    options = {"station": "poly", "max_steps": 4, "distractors": 2, "station_palette": "swapped"}
    single = gymnasium.make("marxbot_mj/FixedGoal-v0", **options)
    vector = gymnasium.make_vec("marxbot_mj/FixedGoal-v0", num_envs=2, **options)
    first, _ = single.reset(seed=6)
    batch, _ = vector.reset(seed=[6, 7])
    np.testing.assert_array_equal(batch["scan_distance"][0], first["scan_distance"])
    np.testing.assert_array_equal(batch["scan_colour"][0], first["scan_colour"])
    plain, _ = gymnasium.make("marxbot_mj/FixedGoal-v0", station="poly", max_steps=4).reset(seed=6)
    assert not np.array_equal(plain["scan_colour"], first["scan_colour"])
    single.close()
    vector.close()


def test_datasets_record_the_variants_they_were_made_in(tmp_path):
    from marxbot_mj.data.dataset import Dataset
    from marxbot_mj.episode.runs import GenerateConfig
    from marxbot_mj.runner.generate import generate

    episode = E.EpisodeConfig(
        station="poly", station_scale=0.9, station_palette="random", distractors=2, max_steps=40
    )
    generate(GenerateConfig(episode, runs=3, seed=2), tmp_path, progress=False)
    recorded = Dataset.open(tmp_path).config
    assert recorded["station_scale"] == 0.9 and recorded["distractors"] == 2
    assert recorded["station_palette"] == "random"
    from marxbot_mj.bench import _bare_replay_control_steps_per_s

    with pytest.raises(ValueError, match="bare replay builds the reference world only"):
        _bare_replay_control_steps_per_s(str(tmp_path), 1)  # its model has neither


def test_the_task_1_goal_moves_with_the_scaled_station_and_task_2_goals_do_not():
    for scale in (0.9, 1.1):
        _, goal = draw_runs("fixed_goal", "uniform", 0, 1, station_scale=scale)
        np.testing.assert_allclose(goal[0], [0.3048 * scale + C.ROBOT_RADIUS, 0, math.pi])
        env = marxbot_mj.load("fixed_goal", seed=0, station_scale=scale)
        env.reset()
        np.testing.assert_array_equal(env.task.goal, goal[0])
        ring = [draw_runs("ring_goal", "uniform", 4, 3, station_scale=s)[1] for s in (1, scale)]
        np.testing.assert_array_equal(*ring)
