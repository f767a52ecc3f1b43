"""The short switch interval background work runs under, and what comes back after it."""

from __future__ import annotations

import sys
import threading

import pytest

from racon.runtime.gil_handoff import short_switch_interval


@pytest.fixture
def default_interval():
    before = sys.getswitchinterval()
    sys.setswitchinterval(0.005)
    yield 0.005
    sys.setswitchinterval(before)


def test_the_interval_is_short_inside_and_comes_back_after_an_error(default_interval):
    with pytest.raises(RuntimeError), short_switch_interval(0.001):
        assert sys.getswitchinterval() == pytest.approx(0.001)
        raise RuntimeError("intake failed")
    assert sys.getswitchinterval() == pytest.approx(default_interval)


def test_overlapping_bodies_restore_the_interval_after_the_last(default_interval):
    inside, leave = threading.Event(), threading.Event()

    def other():
        with short_switch_interval(0.001):
            inside.set()
            leave.wait(5)

    t = threading.Thread(target=other)
    t.start()
    inside.wait(5)
    with short_switch_interval(0.002):
        # The shorter of the two stays in force while both run.
        assert sys.getswitchinterval() == pytest.approx(0.001)
    assert sys.getswitchinterval() == pytest.approx(0.001)  # the other is still inside
    leave.set()
    t.join(5)
    assert sys.getswitchinterval() == pytest.approx(default_interval)
