"""The trainer service's pure parts: the coordinator's rules on a fake clock, the rollout and
policy codecs, and the trainer proto's conventions and generated code."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import torch

from racon.api import generate
from racon.api.v1 import trainer_pb2 as pb
from racon.distributed.codec import (
    BOOL_KEYS,
    INDEX_KEYS,
    RolloutSpec,
    decode_rollout,
    encode_policy,
    encode_rollout,
    load_policy_bytes,
)
from racon.distributed.coordinator import (
    Action,
    Coordinator,
    CoordinatorConfig,
    Verdict,
    WorkerState,
)
from racon.distributed.errors import BadPolicy, BadRequest, BadRollout, TrainerFull, UnknownWorker
from racon.distributed.learner import build_policies
from racon.env.observations import CONTROL_OBS_DIM, RETRIEVAL_OBS_DIM
from racon.rl.checkpoint import load_policy
from racon.rl.rollout import STEP_KEYS
from racon.rl.train import TrainConfig, config_to_dict

SPEC = RolloutSpec(
    horizon=4, obs_r=RETRIEVAL_OBS_DIM, act_r=25, obs_c=CONTROL_OBS_DIM, act_c=28, databases=2
)
MB = 1 << 20


def fake_rollout(spec: RolloutSpec = SPEC, n: int = 3, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    roll = {}
    for key in STEP_KEYS:
        shape = (spec.horizon, n, *spec.trailing(key))
        if key in BOOL_KEYS:
            roll[key] = rng.random(shape) < 0.2
        elif key in ("goal", "goal_retrieved") or key.startswith("ref_"):
            roll[key] = rng.random(shape)
        elif key in INDEX_KEYS:
            roll[key] = rng.integers(0, spec.databases, shape)
        else:
            roll[key] = rng.standard_normal(shape).astype(np.float32)
    roll["episode_lengths"] = [12, 40]
    roll["reasons"] = {"fall": 1, "left_reference": 2, "timeout": 1}
    return roll


# --- the coordinator ----------------------------------------------------------------------


def coordinator(**kw) -> Coordinator:
    cfg = dict(horizon=4, iterations=10, default_envs=3, rollout_deadline_s=10, idle_timeout_s=30)
    cfg.update(kw)
    return Coordinator(CoordinatorConfig(**cfg))


def collect(c: Coordinator, wid: str, now: float) -> Verdict:
    a = c.next_task(wid, now)
    assert a.action is Action.COLLECT
    return c.submit(wid, a.task.id, a.task.version, {"w": wid}, 12, 0.1, now + 1)


def test_one_iteration_waits_for_every_collecting_worker():
    c = coordinator()
    a, b = c.register("a", 0, 0).id, c.register("b", 0, 0).id
    ta, tb = c.next_task(a, 0).task, c.next_task(b, 0).task
    assert ta.version == tb.version == 0 and not c.ready()
    assert c.submit(a, ta.id, 0, {}, 12, 0.1, 1) is Verdict.ACCEPTED
    assert not c.ready()  # b still collects with a usable version
    assert c.next_task(a, 1).action is Action.WAIT  # a's rollout waits in the pool
    assert c.submit(b, tb.id, 0, {}, 12, 0.1, 2) is Verdict.ACCEPTED
    assert c.ready()
    batch = c.take_batch(2.5)
    assert batch.samples == 24 and sorted(batch.workers) == sorted([a, b])
    assert batch.t0 == 0 and batch.t_collect == 2.5
    assert c.next_task(a, 3).action is Action.WAIT  # on-policy: nothing until v1
    c.published(1, 4)
    assert c.next_task(a, 4).task.version == 1


def test_a_stalled_worker_is_dropped_after_its_deadline_and_others_go_on():
    c = coordinator(rollout_deadline_s=5)
    a, b = c.register("a", 0, 0).id, c.register("b", 0, 0).id
    c.next_task(b, 0)  # b stalls with its task
    collect(c, a, 0)
    assert not c.ready() and c.expire(4.9) == []
    assert c.expire(5.1) == [b] and c.ready() and c.counters.dropped == 1
    with pytest.raises(UnknownWorker):
        c.next_task(b, 6)
    assert len(c.take_batch(6).rollouts) == 1


def test_a_silent_idle_worker_is_dropped():
    c = coordinator(idle_timeout_s=3)
    a = c.register("a", 0, 0).id
    assert c.expire(2) == [] and c.expire(3.5) == [a]


def test_a_late_worker_gets_the_current_version_and_is_awaited():
    c = coordinator()
    a = c.register("a", 0, 0).id
    collect(c, a, 0)
    c.take_batch(1)
    c.published(1, 2)
    late = c.register("late", 5, 2.5).id
    task = c.next_task(late, 3).task
    assert task.version == 1
    collect(c, a, 3)
    assert not c.ready()  # the late worker collects with v1: it is awaited
    c.submit(late, task.id, 1, {}, 20, 0.1, 4)
    assert c.ready() and c.take_batch(4).samples == 32


def test_stale_rollouts_are_discarded_on_policy():
    c = coordinator(rollout_deadline_s=100)
    a, b = c.register("a", 0, 0).id, c.register("b", 0, 0).id
    slow = c.next_task(b, 0).task
    collect(c, a, 0)
    c.expire(200)  # b is dropped; but say it had been kept and answered late:
    b = c.register("b", 0, 200).id
    c.take_batch(200)
    c.published(1, 201)
    c.workers[b].task = slow  # an answer for v0 arriving during v1
    assert c.submit(b, slow.id, 0, {}, 12, 0.1, 202) is Verdict.STALE
    assert c.counters.discarded == 1


def test_with_staleness_one_collection_overlaps_learning():
    c = coordinator(max_staleness=1)
    a = c.register("a", 0, 0).id
    collect(c, a, 0)
    c.take_batch(1)  # learning v0 -> v1
    during = c.next_task(a, 1.5).task
    assert during.version == 0  # collects while the learner works
    c.published(1, 2)
    assert c.submit(a, during.id, 0, {}, 12, 0.1, 3) is Verdict.ACCEPTED  # one version old
    assert c.ready() and c.take_batch(3).versions == [0]


def test_unexpected_task_ids_and_finished_training():
    c = coordinator(iterations=1)
    a = c.register("a", 0, 0).id
    t = c.next_task(a, 0).task
    assert c.submit(a, "no-such-task", 0, {}, 12, 0.1, 1) is Verdict.UNEXPECTED
    c.workers[a].task = t
    c.submit(a, t.id, 0, {}, 12, 0.1, 1)
    c.take_batch(1)
    assert c.next_task(a, 1.2).action is Action.WAIT  # the last update runs: nothing to do
    c.published(1, 2)
    assert c.finished and c.next_task(a, 2).action is Action.STOP and c.state() == "finished"


def test_a_rejected_payload_frees_the_worker_and_leaving_releases_its_task():
    c = coordinator()
    a, b = c.register("a", 0, 0).id, c.register("b", 0, 0).id
    c.next_task(a, 0)
    c.reject(a, "garbage", 1)
    assert c.workers[a].state is WorkerState.IDLE and c.counters.rejected == 1
    assert c.next_task(a, 1).task.version == 0  # may collect again at once
    collect(c, b, 1)
    assert not c.ready()
    c.leave(a, 2)
    assert c.ready() and c.counters.dropped == 0


def test_registration_limits():
    c = coordinator(max_workers=1, max_envs_per_worker=64)
    with pytest.raises(BadRequest):
        c.register("big", 65, 0)
    w = c.register("", 0, 0)
    assert w.num_envs == 3 and w.name == "worker-0"
    with pytest.raises(TrainerFull):
        c.register("more", 0, 0)


def test_workers_get_distinct_seeds():
    c = coordinator(max_workers=5)
    seeds = {c.register("x", 0, 0).seed for _ in range(5)}
    assert len(seeds) == 5


# --- rollouts on the wire -----------------------------------------------------------------


def test_rollouts_round_trip():
    roll = fake_rollout()
    out = decode_rollout(encode_rollout(roll), SPEC, 3, 64 * MB)
    for key in STEP_KEYS:
        np.testing.assert_array_equal(out[key], roll[key])
    assert out["obs_c"].dtype == np.float32 and out["goal"].dtype == np.float64
    assert out["episode_lengths"] == [12, 40] and out["reasons"] == {
        "fall": 1,
        "left_reference": 2,
        "timeout": 1,
    }


def _npz(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _arrays(roll: dict) -> dict:
    a = {k: roll[k] for k in STEP_KEYS}
    a.update(
        episode_lengths=np.array(roll["episode_lengths"]),
        reasons_fall=np.int64(1),
        reasons_left_reference=np.int64(0),
        reasons_timeout=np.int64(0),
    )
    return a


def _with(**changes) -> bytes:
    a = _arrays(fake_rollout())
    for k, v in changes.items():
        if v is None:
            del a[k]
        else:
            a[k] = v
    return _npz(a)


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        (b"not a zip at all", "not an npz"),
        (b"PK\x03\x04" + b"\0" * 40, "not an npz"),
        (_with(obs_c=np.zeros((4, 3, CONTROL_OBS_DIM - 1), np.float32)), "shape"),
        (_with(act_c=np.zeros((4, 2, 28), np.float32)), "shape"),  # another env count
        (_with(done=np.zeros((4, 3), np.float32)), "dtype"),
        (_with(goal=np.full((4, 3), np.nan)), "NaN"),
        (_with(fake_db=np.full((4, 3), 2)), "indices outside 0..1"),
        (_with(fake_db=np.full((4, 3), -1)), "indices outside 0..1"),
        (_with(fake_db=np.zeros((4, 3), np.float32)), "dtype"),
        (_with(fake=None), "missing"),
        (_with(extra=np.zeros(3)), "unexpected"),
        (_with(obs_r=np.array([{"pickled": 1}] * 3, dtype=object)), "cannot read"),
        (_with(episode_lengths=np.array([-1])), "episode_lengths"),
    ],
)
def test_malformed_rollouts_are_refused(payload, message):
    with pytest.raises(BadRollout, match=message):
        decode_rollout(payload, SPEC, 3, 64 * MB)


def test_size_limits_are_checked_before_unpacking():
    data = encode_rollout(fake_rollout())
    with pytest.raises(BadRollout, match="larger"):
        decode_rollout(data, SPEC, 3, len(data) - 1)
    assert len(data) < SPEC.max_payload_bytes(3)  # the trainer's bound fits
    one = RolloutSpec(horizon=1, obs_r=1, act_r=1, obs_c=1, act_c=1, fake=(1, 1))
    assert len(encode_rollout(fake_rollout(one, n=1))) < one.max_payload_bytes(1)


# --- policies on the wire -----------------------------------------------------------------


def test_policy_bytes_round_trip_and_serve(tmp_path):
    cfg = TrainConfig(policy_hidden=[16, 16])
    ctrl, retr = build_policies(cfg, RETRIEVAL_OBS_DIM, CONTROL_OBS_DIM, 28)
    ctrl.norm.update(torch.randn(50, 190))  # normaliser buffers travel too
    blob = encode_policy(ctrl, retr, config_to_dict(cfg), version=7, iteration=7, samples=99)
    ctrl2, retr2 = build_policies(cfg, RETRIEVAL_OBS_DIM, CONTROL_OBS_DIM, 28)
    load_policy_bytes(blob, ctrl2, retr2)
    for a, b in ((ctrl, ctrl2), (retr, retr2)):
        for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
            assert torch.equal(x, y), k
    # The same bytes are a checkpoint the serving controller loads.
    path = tmp_path / "v7.safetensors"
    path.write_bytes(blob)
    policy = load_policy(path)
    assert policy.version.startswith("racon@7:")
    with pytest.raises(BadPolicy):
        load_policy_bytes(b"junk", ctrl2, retr2)
    small, _ = build_policies(
        TrainConfig(policy_hidden=[8]), RETRIEVAL_OBS_DIM, CONTROL_OBS_DIM, 28
    )
    with pytest.raises(BadPolicy, match="ctrl"):
        load_policy_bytes(blob, small, retr2)


# --- the proto ----------------------------------------------------------------------------


def test_trainer_proto_follows_the_conventions_and_is_generated():
    assert pb.DESCRIPTOR.package == "racon.v1"
    fields = [f for m in pb.DESCRIPTOR.message_types_by_name.values() for f in m.fields]
    assert all(f.name == f.name.lower() for f in fields)
    for enum in pb.DESCRIPTOR.enum_types_by_name.values():
        assert enum.values[0].name.endswith("_UNSPECIFIED") and enum.values[0].number == 0
    stale = [n for n in generate.drift() if n.startswith("trainer_")]
    assert stale == [], "run `make proto`"
    assert json.loads(json.dumps(config_to_dict(TrainConfig())))  # configs travel as JSON
