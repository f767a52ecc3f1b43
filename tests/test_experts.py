"""A controller per database (TrainConfig.controller_experts): routing, training, serving."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from typer.testing import CliRunner

from racon.cli import app
from racon.distributed.learner import check_distributed
from racon.env.observations import CONTROL_OBS_DIM
from racon.eval.courses import database_switch
from racon.eval.run import run_course
from racon.rl.checkpoint import load_policy
from racon.rl.experts import Controllers, expert_index, groups, routed
from racon.rl.networks import GaussianPolicy
from racon.rl.train import Trainer, load_train_config

SMOKE = "configs/train/smoke.yaml"


def test_each_database_goes_to_its_expert_and_the_rest_to_the_first():
    names = np.array([["locomotion", "cartwheel"], ["zombie", "cartwheel"]])
    np.testing.assert_array_equal(expert_index(["cartwheel"], names), [[0, 1], [0, 1]])
    np.testing.assert_array_equal(expert_index([], names), np.zeros((2, 2)))
    experts = np.array([1, 0, 1, 1])
    parts = groups(experts, 2)
    assert [k for k, _ in parts] == [0, 1]
    assert [rows.tolist() for _, rows in parts] == [[1], [0, 2, 3]]
    # One expert holding every row acts on the batch itself.
    assert groups(np.array([1, 1]), 2) == [(1, slice(None))]
    assert groups(experts, 1) == [(0, slice(None))]


def test_routed_rows_get_their_own_modules_output():
    torch.manual_seed(0)
    modules = [torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)]
    x = torch.randn(5, 3)
    experts = np.array([0, 1, 1, 0, 1])
    with torch.no_grad():
        out = routed(modules, x, experts)
        for row, k in enumerate(experts):
            torch.testing.assert_close(out[row], modules[k](x[row]))


def test_one_controller_samples_as_its_own_distribution_does():
    policy = GaussianPolicy(4, 2, [8], -1.0)
    obs = torch.randn(6, 4)
    torch.manual_seed(1)
    act, logp = Controllers([policy], []).sample(obs, np.zeros(6, dtype=np.int64))
    torch.manual_seed(1)
    dist = policy.distribution(obs)
    expected = dist.sample()
    torch.testing.assert_close(act, expected, rtol=0, atol=0)
    torch.testing.assert_close(logp, dist.log_prob(expected).sum(-1))
    with pytest.raises(ValueError, match="2 controllers for 0 expert databases"):
        Controllers([policy, policy], [])


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory):
    """A smoke run without experts, with scaled values (its critic has statistics)."""
    run = tmp_path_factory.mktemp("plain")
    args = ["train", SMOKE, "--run-dir", str(run), "--set", "ppo.normalize_value=true"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    return run / "last.safetensors"


def test_an_expert_starts_as_a_copy_and_trains_alone_on_its_database(plain_run, tmp_path):
    """Continued with an expert for cartwheel and nothing but cartwheel references, the
    first controller and its critic do not move; the expert starts from them and learns,
    with value statistics of its own."""
    args = ["train", SMOKE, "--run-dir", str(tmp_path), "--resume-from", str(plain_run)]
    args += ["--set", "ppo.normalize_value=true", "--set", "controller_experts=[cartwheel]"]
    args += ["--set", "env.database_probs=[0.0,1.0]", "--set", "iterations=3"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0 and "resumed" in result.output, result.output
    before, after = load_file(str(plain_run)), load_file(str(tmp_path / "last.safetensors"))
    for key in before:
        if key.startswith(("ctrl.", "ctrl_critic.")):
            torch.testing.assert_close(after[key], before[key], rtol=0, atol=0)
    moved = [
        k
        for k in before
        if k.startswith("ctrl.mean.")
        and not torch.equal(after[f"ctrl@cartwheel.{k[5:]}"], before[k])
    ]
    assert moved  # the expert's weights left the copy
    # Its critic's statistics restarted: one rollout's returns (16 characters, 8 steps).
    assert after["ctrl_critic@cartwheel.value_norm.count"].item() == pytest.approx(128, abs=1)
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    assert float(rows[-1]["ctrl@cartwheel/value_loss"]) > 0
    assert not rows[-1].get("ctrl/value_loss")  # the first controller had no steps


def test_each_controller_is_updated_on_its_own_databases_steps(tmp_path, monkeypatch):
    import racon.rl.train as train_module

    sizes: dict[int, int] = {}
    real_update = train_module.ppo_update

    def recording(policy, critic, opt, batch, cfg):
        if policy is not trainer.retr:
            sizes[trainer.ctrls.index(policy)] = batch["obs"].shape[0]
        return real_update(policy, critic, opt, batch, cfg)

    monkeypatch.setattr(train_module, "ppo_update", recording)
    cfg = load_train_config(SMOKE, ["controller_experts=[cartwheel]"])
    trainer = Trainer(cfg, tmp_path)
    try:
        roll = trainer.collect()
        trainer.learn(roll, 0.0, 0.0)
        on_cartwheel = roll["reference_db"] == trainer.env.table.names.index("cartwheel")
    finally:
        trainer.env.close()
    assert 0 < on_cartwheel.mean() < 1  # half the characters start on cartwheel
    assert sizes == {0: int((~on_cartwheel).sum()), 1: int(on_cartwheel.sum())}


def test_a_served_policy_acts_with_each_references_controller(plain_run, tmp_path):
    args = ["train", SMOKE, "--run-dir", str(tmp_path), "--resume-from", str(plain_run)]
    args += ["--set", "ppo.normalize_value=true", "--set", "controller_experts=[cartwheel]"]
    args += ["--set", "iterations=3"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    policy = load_policy(tmp_path / "last.safetensors")
    assert list(policy.experts) == ["cartwheel"]
    obs = np.random.default_rng(0).normal(size=(3, CONTROL_OBS_DIM)).astype(np.float32)
    names = np.array(["cartwheel", "locomotion", "zombie"])
    acted = policy.control_actions(obs, names)
    with torch.no_grad():
        x = torch.from_numpy(obs)
        expert, first = policy.experts["cartwheel"], policy.ctrl
        np.testing.assert_allclose(acted[0], expert.mean(expert.norm(x[:1]))[0].clamp(-3, 3))
        np.testing.assert_allclose(acted[1:], first.mean(first.norm(x[1:])).clamp(-3, 3))
    with pytest.raises(ValueError, match="a controller per database"):
        policy.control_actions(obs)
    # The evaluation runs it: walking, then cartwheel references, then walking.
    course = database_switch(episodes=4, seconds=3.0)
    rec, _ = run_course(policy, course, ("locomotion", "cartwheel"))
    assert rec.alive.any()


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ("controller_experts=[cartweel]", "names databases not trained on: cartweel"),
        ("controller_experts=[cartwheel,cartwheel]", "controller_experts repeats a name"),
    ],
)
def test_a_bad_controller_experts_setting_is_a_clear_error(tmp_path, setting, message):
    result = CliRunner().invoke(app, ["train", SMOKE, "--run-dir", str(tmp_path), "--set", setting])
    said = " ".join(result.output.split())
    assert result.exit_code == 2 and message in said, result.output


def test_what_one_controller_assumes_refuses_experts():
    with pytest.raises(ValueError, match="ema_decay averages one controller"):
        load_train_config(SMOKE, ["controller_experts=[cartwheel]", "ema_decay=0.99"])
    with pytest.raises(ValueError, match="not supported by the distributed trainer"):
        check_distributed(load_train_config(SMOKE, ["controller_experts=[cartwheel]"]))
