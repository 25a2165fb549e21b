"""Closed-loop evaluation of a tiny trained model, and the experiment runner end to end."""

import json
from dataclasses import replace

import numpy as np
import pytest

from marxbot_mj.data.dataset import Dataset
from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.episode.runs import draw_runs
from marxbot_mj.runner.generate import GenerateConfig, generate
from training.fit.config import TrainConfig
from training.fit.train import train
from training.net.config import ModelConfig
from training.stages.config import EvaluateConfig
from training.stages.evaluate import evaluate, network_digest
from training.stages.experiment import dataset_dir, run_experiment
from training.stages.presets import PRESETS, get_preset
from training.stages.report import publish


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    generate(GenerateConfig(runs=12, seed=0), root / "data", progress=False)
    config = TrainConfig(model=ModelConfig("baseline"), max_epochs=2, patience=2, batch_size=512)
    return train(config, root / "data", root / "train", progress=False, log=lambda *_: None)


@pytest.fixture(scope="module")
def evaluated(tiny_model, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    metrics = evaluate(tiny_model, out, EvaluateConfig(runs=6, demos=False, rerun=True))
    return out, metrics


def test_learned_and_expert_start_from_the_same_poses(evaluated):
    out, _ = evaluated
    learned, expert = Dataset.open(out / "learned"), Dataset.open(out / "expert")
    assert learned.num_runs == expert.num_runs == 6
    assert np.array_equal(learned.runs["initial_pose"], expert.runs["initial_pose"])
    # unseen starts: the evaluation seed is not the training data's
    train_starts, _ = draw_runs("fixed_goal", "uniform", 0, 12)
    assert not np.isin(learned.runs["initial_pose"][:, 0], train_starts[:, 0]).any()


def test_the_network_drove_and_the_expert_labelled_every_visited_state(evaluated):
    out, _ = evaluated
    learned = Dataset.open(out / "learned").steps(
        keys=["applied_command", "expert_command_clamped"]
    )
    assert not np.allclose(learned["applied_command"], learned["expert_command_clamped"])
    assert np.all(np.abs(learned["applied_command"]) <= 0.3 + 1e-6)


def test_metrics_file_has_both_rows(evaluated):
    out, metrics = evaluated
    on_disk = json.loads((out / "metrics.json").read_text())
    for who in ("learned", "expert"):
        row = on_disk[who]
        for key in (
            "success_strict",
            "success_docking",
            "final_position_error_m",
            "time_to_goal_s",
            "station_contact_fraction",
            "path_length_vs_reference",
            "command_vs_expert_along_own_trajectory",
        ):
            assert key in row, (who, key)
    assert on_disk["expert"]["success_strict"] >= 5 / 6
    assert on_disk["expert"]["command_vs_expert_along_own_trajectory"][
        "r2_linear"
    ] == pytest.approx(1.0)
    assert on_disk["expert"]["path_length_vs_reference"]["median"] == pytest.approx(1.0)
    assert metrics["figures"] and all(p.endswith(".png") for p in metrics["figures"])
    assert metrics["recordings"] and all(p.endswith(".rrd") for p in metrics["recordings"])


def test_evaluating_a_damaged_checkpoint_is_a_clear_error(tmp_path):
    bad = tmp_path / "checkpoint.safetensors"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="checkpoint"):
        evaluate(bad, tmp_path / "out", EvaluateConfig(runs=2, demos=False))


def test_a_goal_blind_network_is_refused_on_ring_goals_as_in_training(tiny_model, tmp_path):
    from training.net.checkpoint import load_checkpoint, save_checkpoint

    stored = load_checkpoint(tiny_model)
    info = {**stored.info, "dataset": {**stored.info["dataset"], "task": "ring_goal"}}
    path = save_checkpoint(tmp_path / "relabelled", info, stored.model)  # a valid checksum
    with pytest.raises(ValueError, match="ring_goal: its goal differs from run to run"):
        evaluate(path, tmp_path / "out", EvaluateConfig(runs=2, demos=False))
    assert not (tmp_path / "out").exists()


def test_bad_evaluation_settings_are_refused():
    with pytest.raises(ValueError, match="runs must be a positive integer"):
        EvaluateConfig(runs=0)
    with pytest.raises(ValueError, match="unknown initial poses"):
        EvaluateConfig(initial_poses="sideways")


def test_dataset_cache_is_keyed_by_config(tmp_path):
    a = dataset_dir(GenerateConfig(runs=10), tmp_path)
    assert a == dataset_dir(GenerateConfig(runs=10), tmp_path)
    assert a != dataset_dir(GenerateConfig(EpisodeConfig(station="poly"), runs=10), tmp_path)


def test_a_training_whose_network_task_or_settings_do_not_fit_is_refused():
    from training.net.config import ModelConfig
    from training.stages.presets import Training

    with pytest.raises(ValueError, match="exactly where the goal varies"):
        Training("task1", ModelConfig("maxpool", goal_conditioned=True))
    with pytest.raises(ValueError, match="exactly where the goal varies"):
        Training("task2", ModelConfig("maxpool"), EpisodeConfig(task="ring_goal"))
    with pytest.raises(ValueError, match=r"\['sead'\] are not TrainConfig settings"):
        Training("typo", ModelConfig("maxpool"), train={"sead": 1})
    with pytest.raises(ValueError, match="the preset sets the recipe"):
        Training("recipe", ModelConfig("maxpool"), train={"recipe": "paper"})
    for preset in PRESETS.values():
        for t in preset.trainings:
            assert preset.train_config(t).model is t.model


def test_unknown_preset_names_the_choices():
    with pytest.raises(ValueError, match="quickstart"):
        get_preset("everything")


@pytest.mark.parametrize(
    "name, measured",
    # wall minutes on the 2-core AMD EPYC: whole runs (2026-12-23: the quickstart,
    # task1-poly); task2-poly-dagger (2026-12-17, before the training step was sped up) as the
    # sum of its stages run apart (dataset 6 min; per seed round 0 ~10, rounds 1 and 2 24-30
    # each, the final evaluation 13-19)
    [("quickstart", 2.7), ("task1-poly", 20.8), ("task2-poly-dagger", 240.0)],
)
def test_a_preset_s_expected_time_is_near_what_it_took(name, measured):
    # The replanning expert runs ~10x slower than smooth; the estimate must know (it said
    # 26 min for task2-poly-dagger once).
    assert 0.7 * measured <= PRESETS[name].minutes() <= 1.3 * measured


def test_quickstart_pipeline_at_tiny_size(tmp_path):
    preset = replace(
        PRESETS["quickstart"], data_runs=10, eval_runs=3, max_epochs=2, patience=2, demos=False
    )
    report = run_experiment(preset, tmp_path / "exp", data_root=tmp_path / "data")
    text = report.read_text()
    assert "| baseline |" in text and "0.538" in text  # our row beside the paper's
    assert "## Closed loop" in text and "expert (mono)" in text
    assert (tmp_path / "exp" / "timings.json").exists()
    copied = publish(tmp_path / "exp", tmp_path / "published")
    assert (tmp_path / "published" / "report.md").read_text() == text
    assert len(copied) > 3 and all(p.exists() for p in copied)
    assert text.count("![") == len(copied) - 1
    from PIL import Image

    figure = next(p for p in copied if p.suffix == ".png")
    with Image.open(figure) as image:
        assert image.mode == "P" and image.size[0] > 300  # a compact copy of the whole figure
    # A second call reuses every finished stage, and adds no time to the stages it reuses.
    before = (tmp_path / "exp" / "baseline" / "eval" / "metrics.json").stat().st_mtime
    timings = json.loads((tmp_path / "exp" / "timings.json").read_text())
    run_experiment(preset, tmp_path / "exp", data_root=tmp_path / "data")
    assert (tmp_path / "exp" / "baseline" / "eval" / "metrics.json").stat().st_mtime == before
    assert json.loads((tmp_path / "exp" / "timings.json").read_text()) == timings
    # Trained on (one more epoch), the network changed: its stale evaluation is not reused.
    evaluation = tmp_path / "exp" / "baseline" / "eval" / "metrics.json"
    first = json.loads(evaluation.read_text())["network"]
    run_experiment(replace(preset, max_epochs=3), tmp_path / "exp", data_root=tmp_path / "data")
    again = json.loads(evaluation.read_text())["network"]
    assert again != first and again == network_digest(tmp_path / "exp" / "baseline" / "train")
    kept = tmp_path / "exp" / "baseline" / f"eval-{first}-3runs-seed7" / "metrics.json"
    assert json.loads(kept.read_text())["network"] == first  # the old evaluation, not lost


def test_publishing_refuses_figures_outside_the_report(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "report.md").write_text("![x](../../outside.png)\n")
    with pytest.raises(ValueError, match="outside the report's folder"):
        publish(tmp_path / "out", tmp_path / "dest" / "inner")


def test_a_released_controller_is_small_loads_and_rebuilds_from_its_card(
    tiny_model, evaluated, tmp_path, capsys
):
    from marxbot_cli.main import main
    from training.net.checkpoint import load_checkpoint

    out, metrics = evaluated
    folder = tmp_path / "models" / "tiny"
    argv = ["release", "--train", str(tiny_model.parent), "--eval", str(out)]
    assert main([*argv, "--out", str(folder), "--name", "tiny baseline"]) == 0
    released = load_checkpoint(folder)
    assert not released.last and released.optimizer is None  # the best weights alone
    assert folder.joinpath("checkpoint.safetensors").stat().st_size < 5_000_000
    assert folder.joinpath("checkpoint.safetensors").stat().st_mode & 0o777 == 0o644  # readable
    card = (folder / "README.md").read_text()
    assert "# tiny baseline" in card and "docking (2 cm, 5°)" in card
    assert "marxbot-mj generate --task fixed_goal --station mono --runs 12" in card
    assert "marxbot-mj train --data logs/data/run --arch baseline" in card
    assert "marxbot-mj evaluate --model logs/train/run --runs 6 --seed 1" in card
    again = evaluate(folder, tmp_path / "again", EvaluateConfig(runs=6, demos=False))
    assert again["learned"]["runs"] == 6  # evaluate loads the folder
    capsys.readouterr()
    assert main([*argv, "--out", str(folder), "--name", "x"]) == 2  # a release is there
    assert "pass --overwrite" in capsys.readouterr().err
    (folder / "notes.txt").write_text("mine")
    assert main([*argv, "--out", str(folder), "--name", "x", "--overwrite"]) == 0
    assert (folder / "notes.txt").read_text() == "mine" and "# x" in (
        folder / "README.md"
    ).read_text()


def test_a_release_card_gives_the_mean_and_spread_over_the_training_seeds(
    tiny_model, evaluated, tmp_path, capsys
):
    from marxbot_cli.main import main

    out, metrics = evaluated
    other = tmp_path / "seed1"
    other.mkdir()
    second = json.loads(json.dumps(metrics))
    second["learned"]["success_docking"] = metrics["learned"]["success_docking"] + 0.5
    (other / "metrics.json").write_text(json.dumps(second))
    folder = tmp_path / "models" / "tiny"
    argv = ["release", "--train", str(tiny_model.parent), "--eval", str(out), "--out", str(folder)]
    assert main([*argv, "--name", "tiny", "--seed-evals", str(other)]) == 0
    card = (folder / "README.md").read_text()
    low = 100 * metrics["learned"]["success_docking"]
    assert "Over 2 training seeds" in card
    assert f"| docking (2 cm, 5°) | {low + 25:.1f} ({low:.1f} – {low + 50:.1f}) % |" in card
    second["config"]["seed"] += 1  # other starts: not comparable
    (other / "metrics.json").write_text(json.dumps(second))
    assert main([*argv, "--name", "tiny", "--seed-evals", str(other), "--overwrite"]) == 2
    assert "different starts" in capsys.readouterr().err
