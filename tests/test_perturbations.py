"""The perturbations of an episode (marxbot_mj/episode/perturbations.py): each does what its help
says, draws from its own per-run stream, is recorded where the runs are, and leaves the expert
docking; the robustness matrix runs them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from marxbot_cli.main import main
from marxbot_mj.data.dataset import Dataset
from marxbot_mj.episode import rules as E
from marxbot_mj.episode.perturbations import (
    SECTOR_RAYS,
    CommandQueue,
    Perturbations,
    RunNoise,
    perturb_scan,
)
from marxbot_mj.episode.runs import GenerateConfig
from marxbot_mj.runner.generate import generate
from marxbot_mj.world import constants as C
from marxbot_mj.world.scanner import MISS


def _scan():
    """Half the rays hit a surface 0.5 m away in red; the rest see nothing."""
    distance = np.full(C.SCAN_RAYS, C.SCAN_RANGE, np.float32)
    colour = np.tile(MISS, (C.SCAN_RAYS, 1))
    distance[:90], colour[:90] = 0.5, (200, 30, 30)
    return distance, colour


def _perturbed(**options):
    p = Perturbations(**options)
    return perturb_scan(*_scan(), RunNoise(p, seed=3, run=7))


def test_dropped_rays_read_as_the_scanners_no_hit():
    distance, colour = _perturbed(ray_dropout=0.3)
    lost = distance[:90] == C.SCAN_RANGE
    assert 10 < lost.sum() < 45  # about 30 % of the 90 hits
    assert np.all(colour[:90][lost] == MISS) and np.all(colour[:90][~lost] == (200, 30, 30))
    distance, colour = _perturbed(sector_dropout=1.0)
    blank = np.flatnonzero(np.all(colour == MISS, axis=1) & (np.arange(180) < 90))
    assert len(blank) in range(1, SECTOR_RAYS + 1) or len(blank) == 0
    assert (distance == C.SCAN_RANGE).sum() - 90 == len(blank)


def test_grazing_rays_drop_only_where_the_range_changes_fast():
    distance = np.full(C.SCAN_RAYS, C.SCAN_RANGE, np.float32)
    distance[:40] = 0.5  # a surface faced square on: constant range
    # A flat wall 15 cm away met at 60 to 84 degrees of incidence: range h / cos(angle).
    angles = np.radians(60 + 2 * np.arange(13))
    distance[60:73] = 0.15 / np.cos(angles)
    colour = np.tile(np.array([0, 128, 128], np.uint8), (C.SCAN_RAYS, 1))
    p = Perturbations(grazing_dropout=1.0)
    out, _ = perturb_scan(distance, colour, RunNoise(p, 0, 0))
    assert np.all(out[2:39] == 0.5)  # square on: kept
    assert np.all(out[61:67] < C.SCAN_RANGE)  # 62 to 72 degrees: kept
    assert np.all(out[68:72] == C.SCAN_RANGE)  # 76 to 82 degrees: returned nothing


def test_colour_noise_and_brightness_touch_hits_only_within_their_bounds():
    _, colour = _perturbed(colour_noise=0.2)
    red = colour[:90, 0].astype(int)
    assert red.min() >= 160 and red.max() <= 240 and len(set(red)) > 10
    assert np.all(colour[90:] == MISS)
    _, colour = _perturbed(station_brightness=0.8)
    assert np.all(colour[:90] == (160, 24, 24)) and np.all(colour[90:] == MISS)


def test_range_noise_bias_and_scale_move_hits_only_and_stay_in_range():
    distance, _ = _perturbed(scan_noise=0.01, scan_noise_proportional=0.02)
    assert np.all(distance[90:] == C.SCAN_RANGE)
    assert 0.005 < np.std(distance[:90]) < 0.03
    p = Perturbations(range_bias=0.05, range_scale=0.1)
    noise = RunNoise(p, 3, 7)
    distance, _ = perturb_scan(*_scan(), noise)
    expected = np.float32(0.5) * np.float32(noise.range_scale) + np.float32(noise.range_bias)
    assert np.all(distance[:90] == expected) and noise.range_bias != 0
    assert np.all(distance[90:] == C.SCAN_RANGE)


def test_each_perturbation_draws_from_its_own_stream():
    alone, _ = _perturbed(ray_dropout=0.3)
    with_more, colour = _perturbed(ray_dropout=0.3, colour_noise=0.2, scan_noise=0.01)
    assert np.array_equal(alone == C.SCAN_RANGE, with_more == C.SCAN_RANGE)
    other_run = perturb_scan(*_scan(), RunNoise(Perturbations(ray_dropout=0.3), 3, 8))[0]
    assert not np.array_equal(alone, other_run)


def test_lag_applies_each_command_k_steps_late_and_wheel_bias_per_run():
    queue = CommandQueue(2, 2)
    rows = np.array([0, 1])
    sent = [np.array([[0.1 * t, 0.0], [0.0, -0.1 * t]]) for t in range(1, 6)]
    applied = [queue.push(c, rows) for c in sent]
    assert np.all(applied[0] == 0) and np.all(applied[1] == 0)
    for t in range(2, 5):
        assert np.array_equal(applied[t], sent[t - 2])
    config = E.EpisodeConfig(wheel_bias=0.05)
    noise = E.run_noise(config, 0, 4)
    command = np.full((1, 2), 0.2)
    first = E.apply_command(command, config, np.array([0]), [noise])
    again = E.apply_command(command, config, np.array([0]), [noise])
    assert np.array_equal(first, again) and not np.allclose(first, command)  # a fixed gain
    assert np.all(np.abs(first / command - 1) <= 0.05)


def test_the_expert_still_docks_under_the_realistic_setting_and_datasets_record_it(tmp_path):
    from training.stages.robustness import REALISTIC

    episode = E.EpisodeConfig(station="poly", **REALISTIC.perturbed(), sector_dropout=0.2)
    summary = generate(GenerateConfig(episode, runs=12, seed=1), tmp_path, progress=False)
    assert summary["reached_fraction"] == 1.0 and summary["station_contact_fraction"] == 0
    recorded = Dataset.open(tmp_path).config
    assert recorded["lag_steps"] == 1 and recorded["ray_dropout"] == 0.02
    assert recorded["sector_dropout"] == 0.2
    steps = Dataset.open(tmp_path).steps(keys=["scan_colour"])["scan_colour"]
    assert steps.shape[1:] == (180, 3)
    clean = E.EpisodeConfig().to_dict()  # a perfect world's record reads as it always has
    assert list(clean) == ["task", "station", "max_steps", "steps_after_goal", "wheel_noise",
                           "scan_noise", "colour_range", "expert"]  # fmt: skip


def test_uniform_levels_draw_each_runs_levels_between_none_and_the_given_ones():
    """perturbation_levels="uniform": a run plays each level times its own draw from its
    run's stream (brightness: its distance from 1), the same however it is played; fixed levels
    are played as given; lag and the world's variants are not drawn."""
    from marxbot_mj.episode.perturbations import run_levels

    p = Perturbations(scan_noise=0.02, ray_dropout=0.1, station_brightness=0.8, wheel_bias=0.1,
                      lag_steps=1, perturbation_levels="uniform")  # fmt: skip
    runs = [run_levels(p, 5, run) for run in range(200)]
    assert run_levels(p, 5, 3) == runs[3] and RunNoise(p, 5, 3).levels == runs[3]
    noise = np.array([r.scan_noise for r in runs])
    assert 0 <= noise.min() < 0.002 and 0.018 < noise.max() <= 0.02
    assert abs(np.corrcoef(noise, [r.ray_dropout for r in runs])[0, 1]) < 0.25  # each its own
    assert all(0.8 <= r.station_brightness <= 1 and r.lag_steps == 1 for r in runs)
    assert all(r.wheel_noise == 0 for r in runs)  # off stays off
    fixed = Perturbations(scan_noise=0.02)
    assert run_levels(fixed, 5, 3) is fixed
    # A run's scan is the scan of its drawn levels played as fixed ones.
    drawn = runs[7]
    fixed_at = Perturbations(**{**drawn.perturbed(), "perturbation_levels": "fixed"})
    a = perturb_scan(*_scan(), RunNoise(p, 5, 7))
    b = perturb_scan(*_scan(), RunNoise(fixed_at, 5, 7))
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--ray-dropout", "2", "ray_dropout must be a fraction in"),
        ("--lag-steps", "-1", "lag_steps must be a number of control steps"),
        ("--station-brightness", "0", "station_brightness must be a factor"),
        ("--start-radius", "inf", "start_radius must be a distance"),
    ],
)
def test_bad_perturbation_values_are_refused_with_the_rule(tmp_path, capsys, option, value,
                                                           message):  # fmt: skip
    with pytest.raises(SystemExit) as caught:
        main(["generate", "--runs", "2", "--out", str(tmp_path / "x"), option, value])
    assert caught.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_the_robustness_matrix_writes_a_cell_per_level_with_learner_and_expert(tmp_path, capsys):
    out = tmp_path / "robust"
    argv = ["robustness", "--model", "models/task1-poly", "--runs", "2", "--only", "lag_steps",
            "--out", str(out), "--threads", "1"]  # fmt: skip
    assert main(argv) == 0
    record = json.loads((out / "robustness.json").read_text())
    assert list(record["cells"]) == ["clean", "lag_steps=1"]
    assert record["cells"]["lag_steps=1"]["perturbations"] == {"lag_steps": 1}
    cell = json.loads((out / "lag_steps=1" / "metrics.json").read_text())
    assert cell["perturbations"] == {"lag_steps": 1}
    assert record["cells"]["clean"]["expert"]["success_docking"] == 1.0
    assert (out / "figures" / "lag_steps.png").stat().st_size > 5000
    assert "| lag_steps=1 |" in (out / "report.md").read_text()
    assert main([*argv[:-2], "--only", "nonsense", "--threads", "1"]) == 2
    assert "unknown perturbation nonsense" in capsys.readouterr().err


def test_training_augments_scans_reproducibly_and_refuses_what_it_cannot_teach(tmp_path):
    import torch

    from training.fit.augment import augment_batch
    from training.fit.config import TrainConfig

    scan = torch.zeros(64, 4, 180)
    scan[:, 3] = 1.5
    scan[:, 3, :90], scan[:, 0, :90] = 0.5, 0.8
    levels = {"ray_dropout": 0.1, "colour_noise": 0.2, "scan_noise": 0.01, "sector_dropout": 0.5}
    a = augment_batch(scan, levels, torch.Generator().manual_seed(1))
    b = augment_batch(scan, levels, torch.Generator().manual_seed(1))
    assert torch.equal(a, b) and not torch.equal(a, scan)
    lost = a[:, 3, :90] == 1.5
    assert 0.1 < lost.float().mean() < 0.3  # 10 % rays and half the scans' 10-ray sectors
    assert torch.allclose(a[:, :3, :90][lost[:, None].expand(-1, 3, -1)], torch.tensor(128 / 255))
    assert torch.all(a[:, 3, 90:] == 1.5)  # misses stay misses
    assert augment_batch(scan, {}, torch.Generator()) is scan
    with pytest.raises(ValueError, match="lag_steps cannot be learned by augmenting"):
        TrainConfig(augment=Perturbations(lag_steps=1))
    config = TrainConfig(augment=Perturbations(ray_dropout=0.05))
    assert config.to_dict()["augment"] == {"ray_dropout": 0.05}
    assert TrainConfig.from_dict(config.to_dict()) == config
    assert TrainConfig.from_dict({**TrainConfig().to_dict(), "augment": {}}) == TrainConfig()


def test_uniform_augmentation_draws_each_samples_levels_up_to_the_given_ones():
    """`train --perturbation-levels uniform`: each sample's levels are the given ones, each
    times a U(0, 1) draw, so a batch holds clean-looking scans and ones perturbed up to the
    levels; the draws come from the run's generator (reproduced), and the option is recorded."""
    import torch

    from training.fit.augment import augment_batch
    from training.fit.config import TrainConfig

    scan = torch.zeros(4000, 4, 180)
    scan[:, 3] = 1.0
    levels = {"ray_dropout": 0.2, "scan_noise": 0.01}
    a = augment_batch(scan, levels, torch.Generator().manual_seed(3), uniform=True)
    b = augment_batch(scan, levels, torch.Generator().manual_seed(3), uniform=True)
    assert torch.equal(a, b)
    lost = (a[:, 3] == 1.5).float().mean(dim=1)  # each sample's dropped fraction
    fixed = augment_batch(scan, levels, torch.Generator().manual_seed(3))
    assert abs(float((fixed[:, 3] == 1.5).float().mean()) - 0.2) < 0.01
    assert abs(float(lost.mean()) - 0.1) < 0.01  # E[U(0, 1)] x 0.2
    assert float((lost < 0.02).float().mean()) > 0.05  # some samples nearly clean
    assert float(lost.max()) > 0.25  # the top of the range (binomial tails about 0.2)
    kept = a[:, 3] < 1.5
    spread = torch.stack([(a[i, 3][kept[i]] - 1).std() for i in range(200)])
    assert float(spread.min()) < 0.002 < 0.008 < float(spread.max())
    config = TrainConfig(augment=Perturbations(ray_dropout=0.05, perturbation_levels="uniform"))
    assert TrainConfig.from_dict(config.to_dict()) == config
    assert config.to_dict()["augment"]["perturbation_levels"] == "uniform"


def test_train_takes_clean_and_randomised_datasets_together(tmp_path):
    """`train --data A,B`: the runs of both trained on, each keeping its split; a dataset made
    with `--perturbation-levels uniform` records the draw."""
    clean, randomised, run = tmp_path / "clean", tmp_path / "dr", tmp_path / "run"
    base = ["generate", "--runs", "10", "--no-figures", "--threads", "1", "--out"]
    assert main([*base, str(clean)]) == 0
    assert main([*base, str(randomised), "--seed", "1", "--ray-dropout", "0.1",
                 "--wheel-bias", "0.05", "--perturbation-levels", "uniform"]) == 0  # fmt: skip
    recorded = Dataset.open(randomised).config
    assert recorded["perturbation_levels"] == "uniform" and recorded["ray_dropout"] == 0.1
    assert main(["train", "--data", f"{clean},{randomised}", "--out", str(run), "--max-epochs",
                 "1", "--no-progress"]) == 0  # fmt: skip
    info = json.loads((run / "config.json").read_text())
    assert info["data_dir"] == [str(clean), str(randomised)]
    samples = sum(Dataset.open(d).num_steps for d in (clean, randomised))
    splits = json.loads((run / "metrics.json").read_text())["splits"]
    assert sum(s["samples"] for s in splits.values()) == samples
    # Released, its card says what it was trained on and rebuilds both datasets.
    evaluation, card = tmp_path / "eval", tmp_path / "card"
    assert main(["evaluate", "--model", str(run), "--out", str(evaluation), "--runs", "2",
                 "--no-demos", "--no-figures", "--threads", "1"]) == 0  # fmt: skip
    assert main(["release", "--train", str(run), "--eval", str(evaluation), "--out", str(card),
                 "--name", "together"]) == 0  # fmt: skip
    text = (card / "README.md").read_text()
    assert "* DAgger: none." in text and "(trained on together)" in text
    assert "marxbot-mj generate --task fixed_goal" in text
    assert "--ray-dropout 0.1 --wheel-bias 0.05 --perturbation-levels uniform" in text
    assert "marxbot-mj train --data logs/data/run0,logs/data/run1" in text
