"""Evaluation metrics on hand-made cases, courses, and loading checkpoints."""

from __future__ import annotations

import numpy as np
import pytest

from racon.eval import metrics
from racon.eval.courses import speed_steps
from racon.rl.checkpoint import PolicyLoadError, load_policy


def test_velocity_error_counts_only_alive_steps():
    commanded = np.zeros((2, 2, 2))
    commanded[..., 0] = 1.0
    actual = np.zeros((2, 2, 2))
    actual[0, 0] = [1.0, 0.0]  # perfect
    actual[1, 0] = [0.0, 0.0]  # 1 m/s off
    actual[:, 1] = [100.0, 0.0]  # fell: must not count
    alive = np.array([[True, False], [True, False]])
    assert metrics.velocity_error(commanded, actual, alive) == pytest.approx(0.5)


def test_termination_rate_and_length():
    assert metrics.termination_rate(np.array([True, False, False, False])) == 0.25
    assert metrics.mean_length(np.array([300, 150]), 300) == pytest.approx(0.75)


def test_error_after_steps_measures_time_since_change():
    speed = np.array([[1.0], [1.0], [2.0], [2.0], [2.0]])
    actual = np.zeros((5, 1, 2))
    actual[:, 0, 0] = [1.0, 1.0, 1.0, 1.5, 2.0]
    alive = np.ones((5, 1), dtype=bool)
    err = metrics.error_after_steps(speed, actual, alive, fps=1.0, window_s=3.0)
    np.testing.assert_allclose(err, [1.0, 0.5, 0.0])


def test_speed_steps_course_is_seeded_and_in_range():
    a = speed_steps(5, seconds=20, seed=1)
    b = speed_steps(5, seconds=20, seed=1)
    np.testing.assert_array_equal(a.speed, b.speed)
    assert a.speed.min() >= 0.5 and a.speed.max() <= 3.5
    changes = (np.diff(a.speed, axis=0) != 0).sum(axis=0)
    assert np.all(changes >= 2)  # 20 s with a change every 4-7 s


def test_broken_checkpoint_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(PolicyLoadError, match="not a readable safetensors file"):
        load_policy(bad)
