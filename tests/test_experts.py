"""A controller per database (TrainConfig.controller_experts): routing, training, serving."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file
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
        on_cartwheel = roll["acting_db"] == trainer.env.table.names.index("cartwheel")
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


def _train(run, start, *settings: str) -> None:
    """The smoke config trained on from ``start`` into ``run`` with these --set values."""
    args = ["train", SMOKE, "--run-dir", str(run), "--resume-from", str(start)]
    for setting in settings:
        args += ["--set", setting]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output


def test_frozen_policies_act_but_do_not_change(plain_run, tmp_path):
    """Frozen first controller and retrieval policy: they, their critics and their
    observation statistics stay tensor for tensor, while the expert and the discriminator
    learn from the same rollouts."""
    settings = ["controller_experts=[cartwheel]", "frozen=[ctrl,retr]"]
    _train(tmp_path, plain_run, "iterations=4", "ppo.normalize_value=true", *settings)
    before, after = load_file(str(plain_run)), load_file(str(tmp_path / "last.safetensors"))
    kept = [k for k in before if k.startswith(("ctrl.", "ctrl_critic.", "retr.", "retr_critic."))]
    assert any(k.endswith("norm.count") for k in kept)
    for key in kept:
        torch.testing.assert_close(after[key], before[key], rtol=0, atol=0)
    assert not torch.equal(after["ctrl@cartwheel.norm.count"], before["ctrl.norm.count"])
    assert any(not torch.equal(after[k], before[k]) for k in before if k.startswith("disc."))
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    assert float(rows[-1]["ctrl@cartwheel/value_loss"]) > 0
    assert not rows[-1].get("ctrl/value_loss") and not rows[-1].get("retr/value_loss")


def test_frozen_must_name_a_policy_of_the_run():
    with pytest.raises(ValueError, match="frozen names no policy of this run: ctrl@cartwheel"):
        load_train_config(SMOKE, ["frozen=[ctrl@cartwheel]"])


@pytest.fixture(scope="module")
def donor_run(plain_run, tmp_path_factory):
    """The plain run trained on at another discount: the donor of a graft onto it."""
    run = tmp_path_factory.mktemp("donor")
    _train(run, plain_run, "iterations=4", "ppo.normalize_value=true", "gamma=0.99")
    return run / "last.safetensors"


def _graft(base, donor, out, *extra: str):
    args = ["graft", str(base), str(donor), "--database", "cartwheel", "--out", str(out)]
    return CliRunner().invoke(app, [*args, *extra])


def _meta(path) -> dict:
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        return f.metadata()


def test_a_graft_serves_the_donors_controller_for_its_database(plain_run, donor_run, tmp_path):
    import json

    out = tmp_path / "graft.safetensors"
    result = _graft(plain_run, donor_run, out, "--donor-from-base")
    assert result.exit_code == 0, result.output
    base, donor, grafted = (load_file(str(p)) for p in (plain_run, donor_run, out))
    for key, value in grafted.items():
        module, rest = key.split(".", 1)
        if module.endswith("@cartwheel"):
            expected = donor[f"{module.removesuffix('@cartwheel')}.{rest}"]
        else:
            expected = (donor if module == "disc" else base)[key]
        torch.testing.assert_close(value, expected, rtol=0, atol=0)
    assert {k.split(".")[0] for k in grafted} == {
        "ctrl", "ctrl_critic", "retr", "retr_critic", "disc", "ctrl@cartwheel",
        "ctrl_critic@cartwheel",
    }  # fmt: skip
    meta, donor_meta, base_meta = _meta(out), _meta(donor_run), _meta(plain_run)
    cfg = json.loads(meta["config"])
    # Walking keeps the base's discount, the grafted database the donor's.
    assert cfg["gamma"] == 0.97 and cfg["gamma_by_database"] == {"cartwheel": 0.99}
    assert cfg["controller_experts"] == ["cartwheel"]
    assert meta["wall_s"] == donor_meta["wall_s"] and meta["samples"] == donor_meta["samples"]
    assert json.loads(meta["grafted"])["base_wall_s"] == base_meta["wall_s"]
    policy = load_policy(out)
    assert list(policy.experts) == ["cartwheel"]
    # Trained on with the same discounts, no critic's statistics restart.
    run = tmp_path / "on"
    _train(
        run,
        out,
        "iterations=5",
        "ppo.normalize_value=true",
        "controller_experts=[cartwheel]",
        "gamma_by_database={cartwheel: 0.99}",
        "frozen=[ctrl,retr]",
    )
    after = load_file(str(run / "last.safetensors"))
    count = "ctrl_critic@cartwheel.value_norm.count"
    assert after[count].item() > grafted[count].item() > 0


def test_a_graft_never_overwrites_its_inputs(plain_run, donor_run):
    before = plain_run.read_bytes()
    result = _graft(plain_run, donor_run, plain_run)
    assert result.exit_code == 2 and "would overwrite an input" in " ".join(result.output.split())
    assert plain_run.read_bytes() == before


def test_a_graft_counts_both_runs_time_unless_the_donor_continued_the_base(
    plain_run, donor_run, tmp_path
):
    out = tmp_path / "graft.safetensors"
    assert _graft(plain_run, donor_run, out).exit_code == 0
    summed = float(_meta(plain_run)["wall_s"]) + float(_meta(donor_run)["wall_s"])
    assert float(_meta(out)["wall_s"]) == pytest.approx(summed, abs=1e-3)
    # The base did not continue the donor: it trained for less time.
    result = _graft(donor_run, plain_run, out, "--donor-from-base")
    assert result.exit_code == 2 and "trained for less time" in " ".join(result.output.split())


@pytest.mark.parametrize(
    ("database", "message"),
    [
        ("zombie", "the donor was not trained on 'zombie'"),
        (None, "not a readable checkpoint"),
        ("weights only", "the base has no config, feature_layout, iteration"),
    ],
)
def test_a_graft_that_cannot_be_made_is_a_clear_error(
    plain_run, donor_run, tmp_path, database, message
):
    base = plain_run
    if database is None:
        base = tmp_path / "broken.safetensors"
        base.write_bytes(b"not a checkpoint")
        database = "cartwheel"
    elif database == "weights only":
        # Tensors without racon train's metadata.
        base = tmp_path / "bare.safetensors"
        save_file(load_file(str(plain_run)), str(base))
        database = "cartwheel"
    out = tmp_path / "graft.safetensors"
    args = ["graft", str(base), str(donor_run), "--database", database, "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2 and message in " ".join(result.output.split()), result.output
    assert not out.exists()


def test_a_retuned_checkpoint_serves_its_setting_with_the_same_weights(plain_run, tmp_path):
    import json

    out = tmp_path / "retuned.safetensors"
    args = ["retune", str(plain_run), "--query-speed-gain", "locomotion=1.5", "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    before, after = load_file(str(plain_run)), load_file(str(out))
    assert before.keys() == after.keys()
    for key, value in after.items():
        torch.testing.assert_close(value, before[key], rtol=0, atol=0)
    meta, base_meta = _meta(out), _meta(plain_run)
    for key in ("iteration", "samples", "wall_s", "feature_layout"):
        assert meta[key] == base_meta[key]
    gains = {"locomotion": 1.5}
    assert json.loads(meta["retuned"]) == [
        {"query_speed_gain_by_database": {"from": {}, "to": gains}}
    ]
    assert load_policy(out).env_settings["query_speed_gain_by_database"] == gains
    # Retuned again, the history keeps both steps.
    again = tmp_path / "again.safetensors"
    args = ["retune", str(out), "--query-speed-gain", "cartwheel=0.5", "--out", str(again)]
    args += ["--query-speed-gain", "locomotion=1"]
    assert CliRunner().invoke(app, args).exit_code == 0
    history = json.loads(_meta(again)["retuned"])
    assert [c["query_speed_gain_by_database"]["to"] for c in history] == [
        gains,
        {"cartwheel": 0.5, "locomotion": 1.0},
    ]


@pytest.mark.parametrize(
    ("gain", "message"),
    [
        ("locomotion=-1", "gains from 0 to 5"),
        ("locomotion=9", "gains from 0 to 5"),
        ("locomotion", "expected DATABASE=GAIN"),
        ("=1", "expected DATABASE=GAIN"),
        ("locomotion=fast", "expected DATABASE=GAIN"),
    ],
)
def test_a_bad_retune_is_refused_and_writes_nothing(plain_run, tmp_path, gain, message):
    out = tmp_path / "retuned.safetensors"
    args = ["retune", str(plain_run), "--query-speed-gain", gain, "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2 and message in " ".join(result.output.split())
    assert not out.exists()
    same = CliRunner().invoke(
        app, ["retune", str(plain_run), "--query-speed-gain", "1", "--out", str(plain_run)]
    )
    assert same.exit_code == 2 and "would overwrite" in " ".join(same.output.split())


def test_only_serving_settings_are_retunable():
    from racon.rl.retune import retune

    with pytest.raises(ValueError, match="cannot retune"):
        retune({"config": "{}"}, {"torque_limit_scale": 2.0})
    with pytest.raises(ValueError, match="not a checkpoint written by racon train"):
        retune({}, {"query_speed_gain_by_database": {"locomotion": 1.0}})
