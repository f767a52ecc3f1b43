"""The garbage-collector pause recorder and the freeze the controller can do at start-up."""

import gc

import pytest
from prometheus_client import generate_latest

from racon.runtime.gc_pauses import GcPauseRecorder, freeze_survivors
from racon.serving.bench import gc_pause_summary
from racon.serving.metrics import ControllerMetrics


def test_each_collection_is_recorded_once_with_its_generation():
    rec = GcPauseRecorder().install()
    try:
        gc.collect(2)
        gc.collect(0)
        pauses = rec.drain()
    finally:
        rec.remove()
    # Other threads may collect too; ours are there, in order, and took some time.
    gens = [g for g, _ in pauses]
    assert 2 in gens and 0 in gens[gens.index(2) + 1 :]
    assert all(s >= 0 for _, s in pauses) and max(s for _, s in pauses) > 0
    assert rec.drain() == []


def test_a_removed_recorder_records_nothing_and_the_deque_is_bounded():
    rec = GcPauseRecorder(keep=2).install()
    for _ in range(5):
        gc.collect(0)
    rec.remove()
    assert len(rec.drain()) == 2
    gc.collect()
    assert rec.drain() == []
    rec.remove()  # twice is harmless


def test_pauses_reach_the_histogram_by_generation():
    m = ControllerMetrics()
    m.observe_gc_pauses([(0, 0.0002), (2, 0.03), (2, 0.004)])
    value = m.registry.get_sample_value
    assert value("racon_controller_gc_pause_seconds_count", {"generation": "0"}) == 1
    assert value("racon_controller_gc_pause_seconds_count", {"generation": "1"}) == 0
    g2_sum = value("racon_controller_gc_pause_seconds_sum", {"generation": "2"})
    assert g2_sum == pytest.approx(0.034)
    bucket = {"generation": "2", "le": "0.005"}
    assert value("racon_controller_gc_pause_seconds_bucket", bucket) == 1
    # What racon bench serve reads back from the /metrics text.
    summary = gc_pause_summary(generate_latest(m.registry).decode())
    assert summary["0"] == {"collections": 1, "total_ms": 0.2, "longest_at_most_ms": 0.5}
    assert summary["1"] == {"collections": 0, "total_ms": 0.0, "longest_at_most_ms": None}
    assert summary["2"] == {"collections": 2, "total_ms": 34.0, "longest_at_most_ms": 33.333}
    # A server without the metric: not counted, rather than no collections.
    assert gc_pause_summary("racon_controller_sessions 3.0\n") is None


def test_freeze_moves_what_is_alive_out_of_the_collections_reach():
    kept = [[i] for i in range(1000)]
    try:
        frozen = freeze_survivors()
        assert frozen >= 1000 and gc.get_freeze_count() == frozen
        # The generations a collection walks no longer hold it.
        assert all(o is not kept for o in gc.get_objects())
    finally:
        gc.unfreeze()
    assert gc.get_freeze_count() == 0 and any(o is kept for o in gc.get_objects())
