"""Learning code: advantage estimation, the discriminator loss, the real loop on a tiny budget."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file
from typer.testing import CliRunner

from racon.cli import app
from racon.database.features import LOCOMOTION_V1
from racon.env.observations import RETRIEVAL_OBS_DIM
from racon.rl.checkpoint import Policy, load_policy
from racon.rl.discriminator import discriminator_loss, prior_reward, widen_inputs
from racon.rl.networks import (
    Critic,
    Discriminator,
    GaussianPolicy,
    RetrievalPolicy,
    ValueNormalizer,
)
from racon.rl.ppo import PPOConfig, explained_variance, gae, scheduled_lr
from racon.rl.rollout import bootstrap_states
from racon.rl.train import (
    RewardConfig,
    Trainer,
    control_reward,
    load_train_config,
    retrieval_reward,
)


def test_learning_rate_anneals_linearly_and_only_when_asked():
    fixed = PPOConfig(lr=3e-4)
    assert scheduled_lr(fixed, 0.0) == scheduled_lr(fixed, 0.7) == 3e-4
    cfg = PPOConfig(lr=3e-4, lr_end=1e-4)
    assert scheduled_lr(cfg, 0.0) == pytest.approx(3e-4)
    assert scheduled_lr(cfg, 0.5) == pytest.approx(2e-4)
    assert scheduled_lr(cfg, 1.0) == scheduled_lr(cfg, 3.0) == pytest.approx(1e-4)


def test_run_progress_is_iterations_or_training_time_whichever_is_further(tmp_path):
    from racon.rl.train import Trainer

    cfg = load_train_config(
        "configs/train/smoke.yaml",
        ["iterations=10", "max_wall_s=100", "ppo.lr=3e-4", "ppo.lr_end=1e-4", "torch_threads=1"],
    )
    trainer = Trainer(cfg, tmp_path)
    try:
        trainer.iteration, trainer.wall_s = 2, 50.0  # time is further: half way
        assert trainer.progress() == pytest.approx(0.5)
        assert trainer.set_learning_rate() == pytest.approx(2e-4)
        assert trainer.opt_ctrl.param_groups[0]["lr"] == pytest.approx(2e-4)
        assert trainer.opt_retr.param_groups[0]["lr"] == pytest.approx(2e-4)
        trainer.iteration, trainer.wall_s = 8, 10.0  # iterations are further
        assert trainer.progress() == pytest.approx(0.8)
    finally:
        trainer.env.close()


def test_gae_by_hand():
    rewards = np.array([[1.0], [1.0], [1.0]])
    values = np.array([[0.5], [0.5], [0.5]])
    next_values = np.array([[0.5], [0.5], [2.0]])
    terminal = np.zeros((3, 1))
    done = np.array([[0.0], [1.0], [0.0]])  # a time-out after step 1: bootstrap, but cut the trace
    adv, ret = gae(rewards, values, next_values, terminal, done, gamma=0.5, lam=1.0)
    d2 = 1 + 0.5 * 2.0 - 0.5
    d1 = 1 + 0.5 * 0.5 - 0.5
    d0 = 1 + 0.5 * 0.5 - 0.5
    np.testing.assert_allclose(adv[:, 0], [d0 + 0.5 * d1, d1, d2])
    np.testing.assert_allclose(ret, adv + values)
    fall = gae(rewards, values, next_values, np.array([[0.0], [0.0], [1.0]]), done, 0.5, 1.0)[0]
    assert fall[2, 0] == pytest.approx(1 - 0.5)  # no bootstrap after a fall


def test_gae_with_a_discount_per_step_treats_each_character_by_its_own():
    rng = np.random.default_rng(0)
    rewards, values, next_values = (rng.normal(size=(6, 2)) for _ in range(3))
    terminal = np.zeros((6, 2))
    done = np.zeros((6, 2))
    done[3, 1] = 1.0  # a time-out
    terminal[2, 0] = done[2, 0] = 1.0  # a fall
    gamma = np.array([[0.5, 0.9]] * 6)
    adv, ret = gae(rewards, values, next_values, terminal, done, gamma, 0.95)
    for n, g in enumerate((0.5, 0.9)):
        col = slice(n, n + 1)
        alone = gae(
            rewards[:, col],
            values[:, col],
            next_values[:, col],
            terminal[:, col],
            done[:, col],
            g,
            0.95,
        )
        np.testing.assert_allclose(adv[:, col], alone[0])
        np.testing.assert_allclose(ret[:, col], alone[1])


def test_values_bootstrap_from_the_next_steps_own_state_within_an_episode():
    # Three steps of two characters, one number per state: 10 t + n, and 100 + that for the
    # final observations (taken before the next step's retrieval and goal change).
    obs = (10.0 * np.arange(3)[:, None] + np.arange(2)[None, :])[..., None]
    final = obs + 100.0
    done = np.array([[False, True], [False, False], [False, False]])
    states = bootstrap_states(obs, final, done)
    assert states[0, 0, 0] == obs[1, 0, 0]  # within the episode: the next step's state
    assert states[0, 1, 0] == final[0, 1, 0]  # the episode ended: its final state
    np.testing.assert_array_equal(states[1], obs[2])
    np.testing.assert_array_equal(states[2], final[2])  # the rollout stops: final states
    assert final[0, 0, 0] == 100.0  # the inputs are left alone


def test_explained_variance_by_hand():
    target = np.array([1.0, 2.0, 3.0, 4.0])
    assert explained_variance(target, target) == pytest.approx(1.0)
    assert explained_variance(np.full(4, 2.5), target) == pytest.approx(0.0)  # the mean
    # Off by a constant: every deviation from the mean is still explained.
    assert explained_variance(target + 10.0, target) == pytest.approx(1.0)
    # Backwards: the residual 2 * (t - mean) has four times the targets' variance.
    assert explained_variance(target[::-1].copy(), target) == pytest.approx(-3.0)
    assert np.isnan(explained_variance(target, np.ones(4)))


def test_discriminator_learns_to_tell_apart():
    torch.manual_seed(0)
    disc = Discriminator(6, [32, 32])
    opt = torch.optim.Adam(disc.parameters(), lr=1e-2)
    real = torch.randn(512, 6) + 2.0
    fake = torch.randn(512, 6) - 2.0
    disc.norm.update(real)
    for _ in range(100):
        loss, stats = discriminator_loss(disc, real, fake, gp_weight=1.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert stats["disc_accuracy"] > 0.95
    assert prior_reward(disc, real[:10], 1.0).mean() > prior_reward(disc, fake[:10], 1.0).mean()


def test_a_served_policy_retrieves_as_often_as_its_flag_says_not_by_the_flags_mode():
    # A fresh retrieval policy retrieves with p = 0.2 at every state: its mode (p > 0.5)
    # would never retrieve, which is not what it was trained to do.
    torch.manual_seed(0)
    retr = RetrievalPolicy(RETRIEVAL_OBS_DIM, LOCOMOTION_V1.width, [16], -1.0)
    ctrl = GaussianPolicy(8, 4, [16], -1.0)
    policy = Policy(ctrl=ctrl, retr=retr, version="t@0:0", path="-", env_settings={})
    obs = np.random.default_rng(0).normal(size=(4000, RETRIEVAL_OBS_DIM))
    log_w, flags = policy.retrieval_actions(obs, np.random.default_rng(1))
    assert log_w.shape == (4000, LOCOMOTION_V1.width) and flags.dtype == bool
    assert 0.17 < flags.mean() < 0.23  # binomial deviation at n = 4000: 0.006
    again = policy.retrieval_actions(obs, np.random.default_rng(1))
    assert np.array_equal(flags, again[1]) and np.array_equal(log_w, again[0])
    # The mode, how evaluations ran before, never retrieves here; it stays on request.
    _, by_mode = policy.retrieval_actions(obs, np.random.default_rng(1), flag="mode")
    assert not by_mode.any()
    with pytest.raises(ValueError, match="retrieve-flag"):
        policy.retrieval_actions(obs, np.random.default_rng(1), flag="max")


@pytest.mark.slow
def test_the_retrieval_policy_can_have_its_own_size(tmp_path):
    args = ["train", "configs/train/smoke.yaml", "--run-dir", str(tmp_path)]
    args += ["--set", "iterations=1", "--set", "retrieval_hidden=[8]"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    policy = load_policy(tmp_path / "last.safetensors")
    widths = [m.out_features for m in policy.retr.modules() if isinstance(m, torch.nn.Linear)]
    assert widths[0] == 8  # the retriever's trunk as asked
    ctrl = [m.out_features for m in policy.ctrl.modules() if isinstance(m, torch.nn.Linear)]
    assert ctrl[:2] == [32, 32]  # the controller keeps policy_hidden


def test_value_normaliser_scales_returns_to_unit_deviation_and_back():
    torch.manual_seed(0)
    scale = ValueNormalizer()
    returns = 20.0 + 5.0 * torch.randn(4000)
    for chunk in returns.split(1000):  # rollouts arrive one at a time
        scale.update(chunk.reshape(-1, 1))
    z = scale.normalize(returns)
    assert abs(z.mean().item()) < 1e-3 and abs(z.std().item() - 1.0) < 1e-3
    assert torch.allclose(scale.denormalize(z), returns, atol=1e-4)


def test_a_scaled_critic_predicts_returns_and_is_fitted_in_the_scaled_units():
    torch.manual_seed(0)
    obs, returns = torch.randn(256, 6), 30.0 + 4.0 * torch.randn(256)
    plain, scaled = Critic(6, [16]), Critic(6, [16], normalize_value=True)
    scaled.net.load_state_dict(plain.net.state_dict())
    assert "value_norm.mean" in scaled.state_dict() and "value_norm.mean" not in plain.state_dict()
    assert torch.allclose(plain.value_loss(obs, returns), (plain(obs) - returns).pow(2).mean())
    scaled.update_value_scale(returns)
    # forward() is in returns, the loss in units of the returns' deviation: one variance apart.
    var = returns.var(unbiased=False)
    assert torch.allclose(
        scaled.value_loss(obs, returns) * var, (scaled(obs) - returns).pow(2).mean(), rtol=1e-4
    )
    # A critic that predicts the mean return exactly has the returns' variance as its raw loss.
    with torch.no_grad():
        scaled.net[-1].weight.zero_()
        scaled.net[-1].bias.zero_()
    assert torch.allclose(scaled(obs), torch.full((256,), returns.mean().item()), atol=1e-3)


def test_training_with_scaled_values_keeps_the_statistics_in_its_checkpoint(tmp_path):
    args = ["train", "configs/train/smoke.yaml", "--run-dir", str(tmp_path)]
    args += ["--set", "ppo.normalize_value=true"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    with safe_open(str(tmp_path / "last.safetensors"), framework="pt") as f:
        for critic in ("ctrl_critic", "retr_critic"):
            count = f.get_tensor(f"{critic}.value_norm.count").item()
            assert count == pytest.approx(2 * 16 * 8, abs=1)  # two rollouts of returns
            assert f.get_tensor(f"{critic}.value_norm.mean").item() > 0  # rewards are positive
    # The critics' diagnostics are logged: the running scale is the returns' deviation.
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    for label in ("ctrl", "retr"):
        assert float(rows[-1][f"{label}/value_scale"]) > 0
        assert float(rows[-1][f"{label}/return_std"]) > 0
        assert float(rows[-1][f"{label}/explained_var"]) <= 1.0
        assert float(rows[-1][f"{label}/critic_grad_norm"]) > 0
    result = CliRunner().invoke(app, [*args, "--resume", "--set", "iterations=3"])
    assert result.exit_code == 0 and "resumed" in result.output, result.output
    with safe_open(str(tmp_path / "last.safetensors"), framework="pt") as f:
        # Resumed with the statistics, not started again: three rollouts counted.
        assert f.get_tensor("ctrl_critic.value_norm.count").item() == pytest.approx(3 * 128, abs=1)
    # Continued with another γ, the returns change scale: the statistics restart from the
    # first rollout after it, for both critics.
    result = CliRunner().invoke(
        app, [*args, "--resume", "--set", "iterations=4", "--set", "gamma=0.9"]
    )
    assert result.exit_code == 0, result.output
    with safe_open(str(tmp_path / "last.safetensors"), framework="pt") as f:
        for critic in ("ctrl_critic", "retr_critic"):
            assert f.get_tensor(f"{critic}.value_norm.count").item() == pytest.approx(128, abs=1)
    # So do they when some databases get a discount of their own, and not when it stays.
    per_database = ["--set", "gamma=0.9", "--set", "gamma_by_database={cartwheel: 0.99}"]
    for iterations, rollouts in ((5, 1), (6, 2)):
        result = CliRunner().invoke(
            app, [*args, "--resume", "--set", f"iterations={iterations}", *per_database]
        )
        assert result.exit_code == 0, result.output
        with safe_open(str(tmp_path / "last.safetensors"), framework="pt") as f:
            for critic in ("ctrl_critic", "retr_critic"):
                count = f.get_tensor(f"{critic}.value_norm.count").item()
                assert count == pytest.approx(rollouts * 128, abs=1)


def test_training_smoke_run_and_resume(tmp_path):
    runner = CliRunner()
    run = tmp_path / "run"
    result = runner.invoke(app, ["train", "configs/train/smoke.yaml", "--run-dir", str(run)])
    assert result.exit_code == 0, result.output
    assert (run / "last.safetensors").exists() and (run / "config.json").exists()
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    assert len(rows) == 2 and float(rows[-1]["samples"]) == 2 * 16 * 8
    assert any(name.startswith("events") for name in __import__("os").listdir(run / "tb"))
    result = runner.invoke(
        app,
        [
            "train",
            "configs/train/smoke.yaml",
            "--run-dir",
            str(run),
            "--resume",
            "--set",
            "iterations=3",
            "--set",
            "snapshot_every_s=1e-6",  # every iteration is past the next multiple
        ],
    )
    assert result.exit_code == 0, result.output
    assert "resumed" in result.output
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]
    # Only the resumed iteration ran with snapshots on; its copy is loadable weights.
    snaps = sorted((run / "snapshots").iterdir())
    assert [p.name for p in snaps] == ["it00003.safetensors"]
    with safe_open(str(snaps[0]), framework="pt") as f:
        assert f.metadata()["iteration"] == "3" and "ctrl.mean.0.weight" in f.keys()


def test_a_widened_discriminator_answers_as_before_whatever_the_added_inputs():
    torch.manual_seed(0)
    old = Discriminator(12, [16, 16])
    old.norm.update(torch.randn(100, 12) * 3 + 1)
    new = Discriminator(14, [16, 16])
    new.load_state_dict(widen_inputs(old.state_dict(), 14))
    x = torch.randn(50, 12)
    for extra in (torch.zeros(50, 2), torch.eye(2)[torch.randint(0, 2, (50,))]):
        assert torch.allclose(new(torch.cat([x, extra], 1)), old(x), atol=1e-6)
    with pytest.raises(ValueError, match="more than"):
        widen_inputs(new.state_dict(), 12)


def test_a_database_conditioned_discriminator_continues_a_run_trained_without_it(tmp_path):
    runner = CliRunner()
    run = tmp_path / "plain"
    result = runner.invoke(app, ["train", "configs/train/smoke.yaml", "--run-dir", str(run)])
    assert result.exit_code == 0, result.output
    cond = ["--set", "disc.database_conditioned=true"]
    args = ["train", "configs/train/smoke.yaml", "--run-dir", str(tmp_path / "cond"), *cond]
    result = runner.invoke(
        app, [*args, "--resume-from", str(run / "last.safetensors"), "--set", "iterations=3"]
    )
    assert result.exit_code == 0 and "resumed" in result.output, result.output
    rows = list(csv.DictReader((tmp_path / "cond" / "metrics.csv").open()))
    assert [int(r["iteration"]) for r in rows] == [3]
    assert 0.0 <= float(rows[0]["disc_accuracy"]) <= 1.0
    with safe_open(str(tmp_path / "cond" / "last.safetensors"), framework="pt") as f:
        assert f.get_tensor("disc.net.0.weight").shape[1] == 3 * 53 + 2  # + the one-hot


def test_a_conditioned_discriminator_gets_each_databases_demonstrations_as_labelled(tmp_path):
    cfg = load_train_config("configs/train/smoke.yaml", ["disc.database_conditioned=true"])
    trainer = Trainer(cfg, tmp_path)
    labels = torch.tensor([1, 0, 1, 1, 0, 1])
    real, kept = trainer._real_like(labels)
    assert sorted(kept.tolist()) == list(range(6))
    np.testing.assert_array_equal(real[:, -2:].argmax(1).numpy(), labels[kept].numpy())
    # The one-hot says where each demonstration came from: cartwheel states (database 1)
    # match frames of the cartwheel set only.
    table = trainer.env.table
    states = real[:, :53].numpy()
    frames = table.disc_states(np.arange(table.qpos.shape[0])).astype(np.float32)
    for row, label in zip(states, labels[kept].tolist(), strict=True):
        match = np.flatnonzero(np.abs(frames - row).max(axis=1) < 1e-5)
        assert match.size and set(table.database_of(match).tolist()) == {label}
    trainer.env.close()


def test_the_retrieval_policy_learns_only_where_its_action_decided_the_retrieval(
    tmp_path, monkeypatch
):
    """On the fixed retriever's databases the retrieval policy's action is unused: its
    update takes the other characters' steps only, and with every character on the fixed
    retriever it is not updated at all, while the controller still is."""
    import racon.rl.train as train_module

    sizes: dict[str, list[int]] = {}
    real_update = train_module.ppo_update

    def recording(policy, critic, opt, batch, cfg):
        label = "retr" if policy is trainer.retr else "ctrl"
        sizes.setdefault(label, []).append(batch["obs"].shape[0])
        return real_update(policy, critic, opt, batch, cfg)

    monkeypatch.setattr(train_module, "ppo_update", recording)
    fixed = "env.fixed_retrieval_databases=[cartwheel]"
    cfg = load_train_config("configs/train/smoke.yaml", [fixed])
    trainer = Trainer(cfg, tmp_path / "mixed")
    try:
        roll = trainer.collect()
        on_cartwheel = roll["retr_acted"] == 0
        assert 0 < on_cartwheel.mean() < 1  # half the characters start on cartwheel
        stats = trainer.learn(roll, 0.0, 0.0)
    finally:
        trainer.env.close()
    samples = roll["done"].size
    assert sizes == {"ctrl": [samples], "retr": [int((~on_cartwheel).sum())]}
    assert stats["retr/acted_share"] == pytest.approx(1 - on_cartwheel.mean())

    sizes.clear()
    cfg = load_train_config("configs/train/smoke.yaml", [fixed, "env.database_probs=[0.0,1.0]"])
    trainer = Trainer(cfg, tmp_path / "all_fixed")
    try:
        before = {k: v.clone() for k, v in trainer.retr.state_dict().items()}
        stats = trainer.iterate()
        after = trainer.retr.state_dict()
    finally:
        trainer.env.close()
    assert stats["retr/acted_share"] == 0.0 and list(sizes) == ["ctrl"]
    for key, value in before.items():
        if key.startswith("norm."):
            continue  # the observation statistics still follow the states
        torch.testing.assert_close(after[key], value, rtol=0, atol=0)


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("[cartweel]", "names databases not trained on: cartweel"),
        ("cartwheel", "must be a list of database names"),  # a bare string, not a list
    ],
)
def test_a_bad_fixed_retrieval_database_is_a_clear_error(tmp_path, value, message):
    args = ["train", "configs/train/smoke.yaml", "--run-dir", str(tmp_path)]
    result = CliRunner().invoke(app, [*args, "--set", f"env.fixed_retrieval_databases={value}"])
    said = " ".join(result.output.split())  # the console wraps long lines
    assert result.exit_code == 2 and message in said, result.output


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("{cartweel: 1.0}", "names databases not trained on: cartweel"),
        ("{cartwheel: 2}", "cartwheel: the PD reference weight must be within [0, 1], not 2"),
    ],
)
def test_a_bad_pd_reference_weight_by_database_is_a_clear_error(tmp_path, value, message):
    args = ["train", "configs/train/smoke.yaml", "--run-dir", str(tmp_path)]
    setting = f"env.pd_reference_weight_by_database={value}"
    result = CliRunner().invoke(app, [*args, "--set", setting])
    said = " ".join(result.output.split())  # the console wraps long lines
    assert result.exit_code == 2 and message in said, result.output


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("{cartweel: 0.99}", "names databases not trained on: cartweel"),
        ("{cartwheel: 1.5}", "discounts must lie between 0 and 1, not 1.5"),
        ("[0.99]", "gamma_by_database must be a table of name: value, not [0.99]"),
    ],
)
def test_a_bad_gamma_by_database_is_a_clear_error(tmp_path, value, message):
    args = ["train", "configs/train/smoke.yaml", "--run-dir", str(tmp_path)]
    result = CliRunner().invoke(app, [*args, "--set", f"gamma_by_database={value}"])
    said = " ".join(result.output.split())  # the console wraps long lines
    assert result.exit_code == 2 and message in said, result.output


def test_each_step_is_discounted_by_its_references_database(tmp_path, monkeypatch):
    import racon.rl.train as train_module

    discounts = []
    real_gae = train_module.gae

    def recording(rewards, values, next_values, terminal, done, gamma, lam):
        discounts.append(gamma)
        return real_gae(rewards, values, next_values, terminal, done, gamma, lam)

    monkeypatch.setattr(train_module, "gae", recording)
    cfg = load_train_config("configs/train/smoke.yaml", ["gamma_by_database={cartwheel: 0.99}"])
    trainer = Trainer(cfg, tmp_path)
    try:
        roll = trainer.collect()
        trainer.learn(roll, 0.0, 0.0)
        cartwheel = roll["fake_db"] == trainer.env.table.names.index("cartwheel")
    finally:
        trainer.env.close()
    assert 0 < cartwheel.mean() < 1  # half the characters start on cartwheel
    expected = np.where(cartwheel, 0.99, cfg.gamma).astype(np.float32)
    assert len(discounts) == 2  # the controller's and the retrieval policy's advantages
    for gamma in discounts:
        np.testing.assert_array_equal(gamma, expected)


def test_leaving_the_reference_ends_training_episodes_and_stays_out_of_the_checkpoint(tmp_path):
    """A run that ends cartwheel episodes when the pelvis leaves its reference's tilt logs
    those endings apart from falls; evaluation and serving never apply the rule."""
    args = ["train", "configs/train/smoke.yaml", "--run-dir", str(tmp_path)]
    setting = "env.max_ref_tilt_gap_deg_by_database={cartwheel: 1.0e-6}"
    result = CliRunner().invoke(app, [*args, "--set", setting])
    assert result.exit_code == 0, result.output
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    # Half the characters are on cartwheel, and none can keep within a millionth of a degree.
    assert all(float(r["episode/left_reference"]) > 0 for r in rows)
    policy = load_policy(tmp_path / "last.safetensors")
    assert "max_ref_tilt_gap_deg_by_database" not in policy.env_settings
    bad = CliRunner().invoke(
        app, [*args, "--set", "env.max_ref_tilt_gap_deg_by_database={cartweel: 60}"]
    )
    said = " ".join(bad.output.split())
    assert bad.exit_code == 2 and "names databases not trained on: cartweel" in said, bad.output


def test_a_rollout_does_not_bootstrap_where_a_character_left_its_reference():
    from racon.database import registry
    from racon.env.observations import CONTROL_OBS_DIM
    from racon.env.racon_env import EnvConfig, RaconEnv
    from racon.retrieval.retriever import local_retriever
    from racon.rl.experts import Controllers, Retrievers
    from racon.rl.networks import GaussianPolicy, RetrievalPolicy
    from racon.rl.rollout import collect_rollout

    dbs = {n: registry.load(n) for n in ("locomotion", "cartwheel")}
    cfg = EnvConfig(
        num_envs=8,
        database_probs=(0.5, 0.5),
        threads=1,
        max_ref_tilt_gap_deg_by_database={"cartwheel": 1e-6},
    )
    env = RaconEnv(cfg, dbs, local_retriever(dbs), seed=0)
    try:
        ctrl = GaussianPolicy(CONTROL_OBS_DIM, 28, [16], -1.0)
        retr = RetrievalPolicy(RETRIEVAL_OBS_DIM, 24, [16], -1.0)
        roll = collect_rollout(
            env,
            Controllers([ctrl], []),
            Retrievers([retr], []),
            horizon=6,
            learnable_retriever=True,
        )
    finally:
        env.close()
    assert roll["reasons"]["left_reference"] > 0
    # "fell" marks every step without bootstrapping: falls and departures from the reference.
    assert roll["fell"].sum() == roll["reasons"]["fall"] + roll["reasons"]["left_reference"]


def test_bad_override_is_a_clear_error(tmp_path):
    result = CliRunner().invoke(
        app,
        ["train", "configs/train/smoke.yaml", "--set", "env.no_such=1", "--run-dir", str(tmp_path)],
    )
    assert result.exit_code == 2 and "no setting 'no_such'" in result.output
    result = CliRunner().invoke(
        app,
        [
            "train",
            "configs/train/smoke.yaml",
            "--set",
            "snapshot_every_s=0",
            "--run-dir",
            str(tmp_path),
        ],
    )
    assert result.exit_code == 2 and "snapshot_every_s must be positive" in result.output
    result = CliRunner().invoke(
        app,
        ["train", "configs/train/smoke.yaml", "--set", "ppo.lr=fast", "--run-dir", str(tmp_path)],
    )
    assert result.exit_code == 2 and "PPOConfig.lr must be a number" in result.output
    # YAML 1.1 reads 3e-4 as a string; a number setting takes it as the number it is.
    assert load_train_config(None, ["ppo.lr=3e-4", "snapshot_every_s=1e3"]).ppo.lr == 3e-4


def test_an_override_of_one_weight_keeps_the_other_defaults_of_its_table():
    shipped = load_train_config("configs/train/racon.yaml")
    cfg = load_train_config("configs/train/racon.yaml", ["rewards.ref_terms.ref_vel=0.2"])
    assert cfg.rewards.ref_terms == {**shipped.rewards.ref_terms, "ref_vel": 0.2}
    assert shipped.rewards.ref_terms["ref_loc"] == 0.4  # the default it must not lose
    # A zero turns a default term off; scales and goal ranges merge the same way.
    cfg = load_train_config(
        None,
        [
            "rewards.ref_terms.ref_loc=0",
            "env.ref_scales.vel=1.0",
            "env.goals.speed_mps.zombie=[0, 1]",
        ],
    )
    assert cfg.rewards.ref_terms["ref_loc"] == 0.0 and cfg.rewards.ref_terms["ref_rot"] == 0.3
    assert cfg.env.ref_scales["vel"] == 1.0 and cfg.env.ref_scales["loc"] == 20.0
    assert cfg.env.goals.speed_mps["zombie"] == [0, 1]
    assert cfg.env.goals.speed_mps["locomotion"] == (0.0, 4.0)
    with pytest.raises(ValueError, match=r"RewardConfig\.ref_terms must be a table"):
        load_train_config(None, ["rewards.ref_terms=5"])


def test_reward_weights_combine_the_rollouts_terms():
    terms = {"goal": np.array([0.2, 1.0]), "goal_retrieved": np.array([0.6, 0.0])}
    terms |= {k: np.full(2, 0.5) for k in ("ref_height", "ref_rot", "ref_avel", "ref_loc")}
    terms |= {k: np.zeros(2) for k in ("ref_pose", "ref_vel", "ref_heading")}
    prior = np.array([0.1, 0.3])
    rw = RewardConfig()
    # Eq. 1 as the paper has it: the retrieved state's goal term, not the character's.
    np.testing.assert_allclose(retrieval_reward(rw, terms, prior), [0.7 * 0.6 + 0.3 * 0.1, 0.09])
    rw = RewardConfig(retr_goal=0.5, retr_goal_character=0.5, retr_prior=0.0)
    np.testing.assert_allclose(retrieval_reward(rw, terms, prior), [0.4, 0.5])
    # Eq. 3: the reference terms' weights sum to 1, so each 0.5 makes ref 0.5.
    np.testing.assert_allclose(
        control_reward(RewardConfig(), terms, prior), [0.06 + 0.25 + 0.02, 0.3 + 0.25 + 0.06]
    )


METHODS = ["racon", "fixed_retriever", "plain_disc", "drecon", "amp", "paper"]


def flat_settings(method: str) -> dict:
    """A method's resolved config as dotted keys (``ppo.epochs``), without its name."""
    from dataclasses import asdict

    def walk(d: dict, prefix: str = "") -> dict:
        out = {}
        for key, value in d.items():
            if isinstance(value, dict):
                out.update(walk(value, f"{prefix}{key}."))
            else:
                out[prefix + key] = value
        return out

    settings = walk(asdict(load_train_config(f"configs/train/{method}.yaml")))
    settings.pop("name")
    return settings


@pytest.mark.parametrize(
    ("ablation", "changes"),
    [
        ("plain_disc", {"disc.retrieval_augmented"}),
        # The retrieval policy's size goes with the learnable retriever it sizes.
        ("fixed_retriever", {"env.learnable_retriever", "retrieval_hidden"}),
    ],
)
def test_an_ablation_is_the_shipped_config_with_only_its_one_change(ablation, changes):
    """Besides its one change, an ablation keeps the uniform episode starts it was trained
    with in session 14, before the shipped config's speed-balanced starts (session 17)."""
    shipped, other = flat_settings("racon"), flat_settings(ablation)
    changes = changes | {"env.spawn_speed_balanced"}
    assert {key for key in shipped if shipped[key] != other[key]} == changes


@pytest.mark.parametrize("baseline", ["drecon", "amp"])
def test_a_baseline_learns_with_the_shipped_budget_and_optimiser(baseline):
    """Baselines change the retriever, the reward and the discriminator's input; the budget,
    the network sizes and PPO stay the shipped config's, so a row differs for those alone."""
    shipped, other = flat_settings("racon"), flat_settings(baseline)
    differ = {key for key in shipped if shipped[key] != other[key]}
    allowed = ("env.", "rewards.", "disc.retrieval_augmented", "retrieval_hidden")
    assert differ and all(key.startswith(allowed) for key in differ), differ


TOY = [
    "env.num_envs=8",
    "horizon=4",
    "iterations=1",
    "policy_hidden=[16]",
    "critic_hidden=[16]",
    "disc.hidden=[16]",
    "disc.minibatch=16",
    "disc.updates=1",
    "ppo.minibatch=16",
    "ppo.epochs=1",
]


@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
def test_every_method_config_trains_and_serves_with_the_same_code(tmp_path, method):
    """Each baseline is a config of the one trainer: it trains an iteration at toy size, and
    its checkpoint loads and runs on an evaluation course."""
    from racon.eval.courses import speed_steps
    from racon.eval.run import evaluate

    run = tmp_path / method
    args = ["train", f"configs/train/{method}.yaml", "--run-dir", str(run)]
    for item in TOY:
        args += ["--set", item]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    policy = load_policy(run / "last.safetensors")
    assert policy.trained["iteration"] == 1 and policy.trained["samples"] == 8 * 4
    assert policy.trained["wall_s"] > 0
    out = evaluate(policy, speed_steps(2, seconds=2.0), ("locomotion",))
    assert 0.0 <= out["trate"] <= 1.0 and out["mve_mps"] >= 0.0
    cfg = load_train_config(f"configs/train/{method}.yaml")
    assert policy.env_settings["reference_in_control"] == cfg.env.reference_in_control


def test_a_weight_average_moves_towards_the_live_weights_and_copies_statistics():
    from racon.rl.averaging import update_average

    torch.manual_seed(0)
    live, average = GaussianPolicy(4, 2, [8], -1.0), GaussianPolicy(4, 2, [8], -1.0)
    before = [p.detach().clone() for p in average.parameters()]
    live.norm.update(torch.randn(64, 4) + 3.0)
    update_average(average, live, decay=0.75)
    for avg, old, cur in zip(average.parameters(), before, live.parameters(), strict=True):
        assert torch.allclose(avg, 0.75 * old + 0.25 * cur)
    assert torch.equal(average.norm.mean, live.norm.mean)


def test_a_run_keeping_an_average_trains_the_same_and_writes_servable_averaged_policies(
    tmp_path,
):
    runner = CliRunner()
    base = ["train", "configs/train/smoke.yaml", "--set", "snapshot_every_s=1e-6"]
    plain, kept = tmp_path / "plain", tmp_path / "kept"
    assert runner.invoke(app, [*base, "--run-dir", str(plain)]).exit_code == 0
    result = runner.invoke(app, [*base, "--run-dir", str(kept), "--set", "ema_decay=0.5"])
    assert result.exit_code == 0, result.output
    # The average is never read by training: the same rollouts, losses and weights.
    metrics = lambda run: [  # noqa: E731
        {k: v for k, v in row.items() if not k.startswith(("perf/", "wall_s"))}
        for row in csv.DictReader((run / "metrics.csv").open())
    ]
    assert metrics(kept) == metrics(plain)
    live = load_file(str(kept / "last.safetensors"))
    assert torch.equal(
        live["ctrl.mean.0.weight"], load_file(str(plain / "last.safetensors"))["ctrl.mean.0.weight"]
    )
    # Each snapshot and the last checkpoint have an averaged copy that serves like any other.
    assert sorted(p.name for p in (kept / "averaged").iterdir()) == [
        "it00001.safetensors",
        "it00002.safetensors",
        "last.safetensors",
    ]
    averaged = load_policy(kept / "averaged" / "last.safetensors")
    assert torch.equal(averaged.ctrl.mean[0].weight, live["averaged_ctrl.mean.0.weight"])
    assert not torch.equal(averaged.ctrl.mean[0].weight, live["ctrl.mean.0.weight"])
    result = runner.invoke(app, ["train", "configs/train/smoke.yaml", "--set", "ema_decay=1"])
    assert result.exit_code == 2 and "ema_decay must lie between 0 and 1" in result.output


def test_the_package_lets_openmp_threads_sleep_unless_the_user_chose():
    """OMP_WAIT_POLICY must be set before torch loads libgomp: importing racon sets it to
    PASSIVE, and keeps a value the user set."""
    import os
    import subprocess
    import sys

    code = "import racon, os, torch; print(os.environ['OMP_WAIT_POLICY'])"
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "PASSIVE", out.stderr
    env["OMP_WAIT_POLICY"] = "ACTIVE"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "ACTIVE", out.stderr


def test_a_metric_that_appears_later_widens_the_csv_and_keeps_the_earlier_rows(tmp_path):
    from racon.rl.train import MetricsLog

    log = MetricsLog(tmp_path)
    log.write(1, 10, 0.5, {"a": 1.0})
    log.write(2, 20, 1.0, {"a": 2.0, "b": 3.0})
    log.write(3, 30, 1.5, {"b": 4.0})
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    assert [(r["iteration"], r["a"], r["b"]) for r in rows] == [
        ("1", "1.0", ""),
        ("2", "2.0", "3.0"),
        ("3", "", "4.0"),
    ]
    # A resumed log reads the wider header.
    MetricsLog(tmp_path).write(4, 40, 2.0, {"a": 5.0, "b": 6.0})
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    assert (rows[-1]["a"], rows[-1]["b"]) == ("5.0", "6.0")
