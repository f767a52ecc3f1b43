"""A retrieval policy per database (TrainConfig.retrieval_experts): routing, training, serving."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from typer.testing import CliRunner

from racon.cli import app
from racon.database.features import LOCOMOTION_V1
from racon.distributed.learner import check_distributed
from racon.env.observations import RETRIEVAL_OBS_DIM
from racon.eval.courses import database_switch
from racon.eval.run import run_course
from racon.rl.checkpoint import load_policy
from racon.rl.experts import Retrievers
from racon.rl.networks import RetrievalPolicy
from racon.rl.train import Trainer, load_train_config

SMOKE = "configs/train/smoke.yaml"
WIDTH = LOCOMOTION_V1.width


def _policies(count: int) -> list[RetrievalPolicy]:
    torch.manual_seed(0)
    policies = [RetrievalPolicy(6, WIDTH, [8], -1.0) for _ in range(count)]
    for k, policy in enumerate(policies):
        # Each its own retrieve probability, so rows show whose output they got.
        policy.head[-1].bias.data[-1] = float(k) - 1.0
    return policies


def test_each_query_acts_with_its_databases_retrieval_policy():
    first, cartwheel = _policies(2)
    retrievers = Retrievers([first, cartwheel], ["cartwheel"])
    names = np.array(["cartwheel", "locomotion", "zombie", "cartwheel"])
    obs = torch.randn(4, 6)
    with torch.no_grad():
        log_w, p = retrievers.acting(obs, retrievers.experts(names))
        for row, policy in enumerate([cartwheel, first, first, cartwheel]):
            w, q = policy.acting(obs[row : row + 1])
            torch.testing.assert_close(log_w[row], w[0])
            torch.testing.assert_close(p[row], q[0])
        act, logp = retrievers.sample(obs, retrievers.experts(names))
    assert act.shape == (4, WIDTH + 1) and logp.shape == (4,)
    with pytest.raises(ValueError, match="2 retrieval policies for 0 expert databases"):
        Retrievers([first, cartwheel], [])


def test_one_retrieval_policy_samples_as_it_does_alone():
    (policy,) = _policies(1)
    obs = torch.randn(5, 6)
    torch.manual_seed(3)
    act, logp = Retrievers([policy], []).sample(obs, np.zeros(5, dtype=np.int64))
    torch.manual_seed(3)
    alone = policy.sample(obs)
    torch.testing.assert_close(act, alone[0], rtol=0, atol=0)
    torch.testing.assert_close(logp, alone[1], rtol=0, atol=0)


def _train_on(start, run, *settings: str) -> None:
    args = ["train", SMOKE, "--run-dir", str(run), "--resume-from", str(start)]
    for setting in ("ppo.normalize_value=true", "retrieval_experts=[cartwheel]", *settings):
        args += ["--set", setting]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0 and "resumed" in result.output, result.output


def test_a_retrieval_expert_starts_as_a_copy_and_learns_while_the_frozen_first_stays(
    plain_run, tmp_path
):
    _train_on(plain_run, tmp_path, "frozen=[retr]", "iterations=4")
    before, after = load_file(str(plain_run)), load_file(str(tmp_path / "last.safetensors"))
    kept = [k for k in before if k.startswith(("retr.", "retr_critic."))]
    assert any(k.endswith("norm.count") for k in kept)
    for key in kept:
        torch.testing.assert_close(after[key], before[key], rtol=0, atol=0)
    moved = [k for k in kept if not torch.equal(after[k.replace(".", "@cartwheel.", 1)], before[k])]
    assert any(k.startswith("retr.head.") for k in moved)
    # Its critic's statistics restarted and count this run's cartwheel returns only.
    count = after["retr_critic@cartwheel.value_norm.count"].item()
    assert 0 < count < before["retr_critic.value_norm.count"].item()
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    assert float(rows[-1]["retr@cartwheel/value_loss"]) > 0
    assert not rows[-1].get("retr/value_loss")


def test_each_retrieval_policy_is_updated_on_the_steps_that_query_its_database(
    tmp_path, monkeypatch
):
    import racon.rl.train as train_module

    sizes: dict[int, int] = {}
    real_update = train_module.ppo_update

    def recording(policy, critic, opt, batch, cfg):
        if policy in trainer.retrs:
            sizes[trainer.retrs.index(policy)] = batch["obs"].shape[0]
        return real_update(policy, critic, opt, batch, cfg)

    monkeypatch.setattr(train_module, "ppo_update", recording)
    trainer = Trainer(load_train_config(SMOKE, ["retrieval_experts=[cartwheel]"]), tmp_path)
    try:
        roll = trainer.collect()
        trainer.learn(roll, 0.0, 0.0)
        cartwheel = roll["retr_db"] == trainer.env.table.names.index("cartwheel")
    finally:
        trainer.env.close()
    acted = roll["retr_acted"].astype(bool)
    assert 0 < cartwheel.mean() < 1  # half the characters query cartwheel
    assert sizes == {0: int((acted & ~cartwheel).sum()), 1: int((acted & cartwheel).sum())}


def test_a_served_policy_retrieves_with_each_querys_policy(plain_run, tmp_path):
    _train_on(plain_run, tmp_path, "iterations=3")
    policy = load_policy(tmp_path / "last.safetensors")
    assert list(policy.retrieval_experts) == ["cartwheel"] and not policy.experts
    obs = np.random.default_rng(0).normal(size=(3, RETRIEVAL_OBS_DIM)).astype(np.float32)
    names = np.array(["cartwheel", "locomotion", "zombie"])
    log_w, _ = policy.retrieval_actions(obs, np.random.default_rng(1), databases=names)
    with torch.no_grad():
        x = torch.from_numpy(obs)
        expert, first = policy.retrieval_experts["cartwheel"], policy.retr
        np.testing.assert_allclose(log_w[0], expert.acting(x[:1])[0][0], rtol=1e-6)
        np.testing.assert_allclose(log_w[1:], first.acting(x[1:])[0], rtol=1e-6)
        assert not np.allclose(log_w[0], first.acting(x[:1])[0][0].numpy())
    with pytest.raises(ValueError, match="a retrieval policy per database"):
        policy.retrieval_actions(obs, np.random.default_rng(1))
    # The evaluation runs it: walking, then cartwheel queries, then walking.
    rec, _ = run_course(
        policy, database_switch(episodes=4, seconds=3.0), ("locomotion", "cartwheel")
    )
    assert rec.alive.any()


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        (["retrieval_experts=[cartweel]"], "names databases not trained on: cartweel"),
        (["retrieval_experts=[cartwheel,cartwheel]"], "retrieval_experts repeats a name"),
        (["frozen=[retr@cartwheel]"], "frozen names no policy of this run: retr@cartwheel"),
        (
            ["retrieval_experts=[cartwheel]", "ema_decay=0.99"],
            "ema_decay averages one retrieval policy",
        ),
    ],
)
def test_a_bad_retrieval_experts_setting_is_a_clear_error(settings, message):
    with pytest.raises(ValueError, match=message):
        load_train_config(SMOKE, settings)


def test_the_distributed_trainer_refuses_retrieval_experts():
    cfg = load_train_config(SMOKE, ["retrieval_experts=[cartwheel]", "frozen=[retr@cartwheel]"])
    with pytest.raises(ValueError, match="retrieval_experts is not supported"):
        check_distributed(cfg)
