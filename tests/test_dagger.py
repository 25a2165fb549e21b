"""DAgger: the expert/learner mixture, and the rounds end to end at a tiny size."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from marxbot_mj.data.dataset import Dataset
from marxbot_mj.episode.rules import EpisodeConfig
from marxbot_mj.episode.runs import GenerateConfig
from marxbot_mj.runner.generate import generate
from marxbot_mj.runner.mixture import MixturePolicy
from training.fit.config import TrainConfig
from training.net.config import ModelConfig
from training.stages.config import DaggerConfig
from training.stages.dagger import _labels_need_memory, run_dagger


class Constant:
    """A learner that always asks for the same wheel speeds."""

    def reset(self, n: int) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        return np.tile([0.05, -0.05], (len(obs.active), 1))


def _mixture_runs(tmp_path, beta, threads, name="m"):
    out = tmp_path / f"{name}-{threads}"
    config = GenerateConfig(runs=6, seed=4)
    generate(config, out, threads=threads, policy=MixturePolicy(Constant(), beta, seed=9),
             policy_name=f"mixture {beta}", progress=False)  # fmt: skip
    return Dataset.open(out).steps()


def test_the_mixture_plays_a_run_the_same_whatever_the_threads(tmp_path):
    one, two = _mixture_runs(tmp_path, 0.5, 1), _mixture_runs(tmp_path, 0.5, 2)
    for key in one:
        np.testing.assert_array_equal(one[key], two[key], err_msg=key)
    applied, expert = one["applied_command"], one["expert_command_clamped"]
    from_expert = np.all(applied == expert, axis=1)
    from_learner = np.all(applied == np.float32([0.05, -0.05]), axis=1)
    assert np.all(from_expert | from_learner)
    assert 0.3 < from_expert.mean() < 0.7  # about half the steps each


@pytest.mark.parametrize(("beta", "expert_share"), [(1.0, 1.0), (0.0, 0.0)])
def test_beta_one_is_the_expert_and_zero_the_learner(tmp_path, beta, expert_share):
    steps = _mixture_runs(tmp_path, beta, 1, name=str(beta))
    same = np.all(steps["applied_command"] == steps["expert_command_clamped"], axis=1)
    assert same.mean() == pytest.approx(expert_share, abs=0.02)


def test_bad_mixtures_are_refused():
    with pytest.raises(ValueError, match=r"beta must be a probability in \[0, 1\]"):
        MixturePolicy(Constant(), 1.5, seed=0)
    with pytest.raises(ValueError, match="needs a learner"):
        MixturePolicy(None, 0.5, seed=0)
    with pytest.raises(ValueError, match="eval_seed must differ from data_seed"):
        DaggerConfig(eval_seed=0)
    with pytest.raises(ValueError, match="goal-conditioned"):
        DaggerConfig(episode=EpisodeConfig(task="ring_goal"))


def _tiny() -> DaggerConfig:
    train = TrainConfig(model=ModelConfig("baseline"), batch_size=256, max_epochs=1)
    return DaggerConfig(
        train=train, data_runs=12, rounds=1, runs_per_round=6, eval_runs=4, beta=0.5
    )


def test_dagger_rounds_aggregate_label_and_resume(tmp_path, monkeypatch):
    out = tmp_path / "dagger"
    said = []
    state = run_dagger(_tiny(), out, log=said.append)
    assert _tiny().episode.expert == "smooth"  # the default, whose back-off is a memory:
    assert any("warning" in line and "--expert steady" in line for line in said)
    rounds = state["rounds"]
    assert [r["round"] for r in rounds] == [0, 1] and rounds[1]["beta"] == 0.5
    round_1 = Dataset.open(out / "round_1" / "data")
    assert round_1.config["policy"].startswith("dagger round 1: expert with p=0.5")
    assert rounds[1]["samples_aggregated"] == rounds[0]["samples"] + rounds[1]["samples"]
    trained_on = json.loads((out / "round_1" / "train" / "config.json").read_text())
    assert len(trained_on["dataset"]["paths"]) == 2  # rounds 0 and 1, aggregated
    assert (out / "figures" / "rounds.png").stat().st_size > 10_000
    assert json.loads((out / "dagger.json").read_text())["rounds"] == rounds

    import training.stages.dagger as dagger

    def no_simulation(*args, **kwargs):
        raise AssertionError("a finished round was simulated again")

    monkeypatch.setattr(dagger, "NetworkPolicy", no_simulation)  # round 1 data is complete
    again = run_dagger(_tiny(), out, log=lambda *_: None)
    assert [r["success_docking"] for r in again["rounds"]] == [r["success_docking"] for r in rounds]
    fewer = run_dagger(replace(_tiny(), rounds=0), out, log=lambda *_: None)
    assert [r["round"] for r in fewer["rounds"]] == [0]  # what was asked ...
    kept = json.loads((out / "dagger.json").read_text())
    assert kept["rounds"] == rounds and kept["config"]["rounds"] == 1  # ... round 1 kept
    with pytest.raises(ValueError, match=r"another config \((?!.*rounds).*train\.max_epochs"):
        run_dagger(DaggerConfig(rounds=2, data_runs=12), out, log=lambda *_: None)
    monkeypatch.undo()
    more = run_dagger(replace(_tiny(), rounds=2), out, log=lambda *_: None)  # one more round
    assert [r["round"] for r in more["rounds"]] == [0, 1, 2]
    assert more["rounds"][:2] == rounds and more["rounds"][2]["beta"] == 0.25
    assert (
        len(json.loads((out / "round_2" / "train" / "config.json").read_text())["dataset"]["paths"])
        == 3
    )

    from marxbot_cli.main import main

    released = tmp_path / "released"
    argv = ["release", "--train", str(out / "round_1" / "train"), "--out", str(released)]
    assert main([*argv, "--eval", str(out / "round_1" / "eval"), "--name", "round 1"]) == 0
    card = (released / "README.md").read_text()
    assert "* DAgger: 1 round (data aggregated from 2 datasets)." in card
    build = next(line for line in card.splitlines() if line.startswith("marxbot-mj dagger"))
    assert "--rounds 1 " in build  # this round's, not the last one run
    assert "marxbot-mj evaluate --model logs/dagger/run/round_1/train --runs 4" in card


def test_dagger_presets_relabel_with_an_expert_whose_command_depends_on_the_state_alone():
    from marxbot_mj.episode.rules import MEMORY_EXPERTS
    from training.stages.presets import PRESETS

    for name in ("dagger-poly", "dagger-mono"):
        trainings = PRESETS[name].trainings
        assert trainings and all(t.dagger_rounds > 0 for t in trainings)
        assert {t.episode.expert for t in trainings} == {"steady"}
        assert "steady" not in MEMORY_EXPERTS  # its command depends on the state alone


def test_task2_dagger_drives_near_the_goal_on_a_memoryless_expert_s_commands():
    """The replanning expert's memory (its back-off from a stall) acts only within its near-goal
    law; the pose network's control head is refitted there to the memoryless 'aligning'."""
    from marxbot_mj.episode.rules import MEMORY_EXPERTS
    from marxbot_mj.expert.near_goal import NearGoalConfig
    from marxbot_mj.world.constants import NEAR_GOAL_RELABEL_RADIUS as RELABEL_RADIUS
    from training.stages.presets import PRESETS

    preset = PRESETS["task2-poly-dagger"]
    for t in preset.trainings:
        assert t.dagger_rounds > 0 and t.episode.expert in MEMORY_EXPERTS
        config = preset.train_config(t)
        assert config.control_expert not in (*MEMORY_EXPERTS, "recorded")
        dagger = DaggerConfig(episode=t.episode, train=config)
        assert not _labels_need_memory(dagger)  # so no warning
        assert _labels_need_memory(replace(dagger, train=replace(config, control_epochs=0)))
    assert NearGoalConfig().radius_out < RELABEL_RADIUS  # the law (and back-off) acts within it


def test_the_task2_dagger_preset_starts_from_the_task2_preset_s_networks():
    from training.stages.presets import PRESETS

    plain, dagger = PRESETS["task2-poly"], PRESETS["task2-poly-dagger"]
    for a, b in zip(plain.trainings, dagger.trainings, strict=True):
        assert plain.train_config(a).to_dict() == dagger.train_config(b).to_dict()
        assert a.episode == b.episode and b.dagger_rounds == 2
    assert dagger.rounds_eval_seed not in (dagger.eval_seed, 0)  # unseen by data and final runs


def test_round_zero_can_be_a_dataset_made_before_and_must_hold_its_runs(tmp_path):
    config = replace(_tiny(), rounds=0)
    made = tmp_path / "made"
    generate(GenerateConfig(config.episode, runs=12, seed=0), made, progress=False)
    state = run_dagger(config, tmp_path / "dagger", round_zero=made, log=lambda *_: None)
    assert state["rounds"][0]["data"] == str(made)
    assert not (tmp_path / "dagger" / "round_0" / "data").exists()  # nothing generated again
    again = run_dagger(config, tmp_path / "dagger", log=lambda *_: None)  # resumed without it
    assert again["rounds"][0]["data"] == str(made)
    assert not (tmp_path / "dagger" / "round_0" / "data").exists()
    with pytest.raises(ValueError, match=r"is not 6 runs of seed 0 .*its runs differ"):
        run_dagger(replace(config, data_runs=6), tmp_path / "other", round_zero=made)
    import marxbot_mj.data.dataset as dataset_module

    attrs = dataset_module.Dataset.attrs
    with pytest.MonkeyPatch.context() as patch:  # made with other expert gains
        patch.setattr(dataset_module.Dataset, "attrs", property(
            lambda d: {**attrs.fget(d), "expert_parameters": {"k1": 0.0}}))  # fmt: skip
        with pytest.raises(ValueError, match=r"its expert_parameters differ"):
            run_dagger(config, tmp_path / "fourth", round_zero=made)
    with pytest.raises(ValueError, match="is not a dataset"):
        run_dagger(config, tmp_path / "third", round_zero=tmp_path / "dagger" / "round_0")
