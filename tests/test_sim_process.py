"""A step's frames by column, as the simulation process sends them to the serving process
(the processes themselves run in tests/test_controller.py, every server test in both
modes)."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np

from racon.database import registry
from racon.retrieval.retriever import LocalRetriever
from racon.serving.bench import random_policy
from racon.serving.controller import Controller, ControllerConfig
from racon.serving.goals import GoalInput


def _controller(slots: int) -> Controller:
    cartwheel = registry.load("cartwheel")
    local = LocalRetriever()
    local.register("cartwheel", cartwheel)
    return Controller({"cartwheel": cartwheel}, local, ControllerConfig(slots=slots, threads=1))


def test_a_steps_columns_pickle_and_give_back_its_frames_whole():
    ctl = _controller(3)
    try:
        ctl.policy = random_policy(ctl, hidden=(16,))  # physics: falls and weights vary
        for k in range(2):
            ctl.open(GoalInput(database="cartwheel", direction_rad=0.5 * k, speed_mps=1.0 + k))
        for _ in range(4):
            result = ctl.tick()
        frames = [f for _, f in result.frames]
        columns = pickle.loads(pickle.dumps(result.columns))
        back = columns.frames([f.session_id for f in frames], [f.goal for f in frames])
    finally:
        ctl.close_all()
    assert [f.session_id for f in back] == [f.session_id for f in frames]
    for got, want in zip(back, frames, strict=True):
        for field in dataclasses.fields(want):
            a, b = getattr(got, field.name), getattr(want, field.name)
            if field.name == "reference":
                assert (a.database, a.clip_id, a.frame_in_clip) == (
                    b.database,
                    b.clip_id,
                    b.frame_in_clip,
                )
                np.testing.assert_array_equal(a.qpos, b.qpos)
            elif isinstance(b, np.ndarray):
                np.testing.assert_array_equal(a, b)
            else:
                assert a == b, field.name
    assert frames[0].goal is not frames[1].goal  # each frame kept its own session's goal


def test_a_step_without_sessions_has_no_columns():
    ctl = _controller(1)
    try:
        result = ctl.tick()
    finally:
        ctl.close_all()
    assert result.frames == [] and result.columns is None
