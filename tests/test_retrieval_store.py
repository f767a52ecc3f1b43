"""Database stores (folder and real Redis) and replicas that follow them."""

from __future__ import annotations

import io
import time
import uuid

import numpy as np
import pytest

from racon.database import registry
from racon.database.clipdb import DatabaseError
from racon.retrieval import LocalRetriever, UnknownDatabase
from racon.retrieval.store import (
    DatabaseExists,
    FileStore,
    InvalidName,
    RedisStore,
    StoreError,
    decode_database,
    encode_database,
)
from racon.retrieval.sync import StoreFollower

REDIS_URL = "redis://127.0.0.1:6379/0"


@pytest.fixture(scope="module")
def zombie():
    return registry.load("zombie")


@pytest.fixture(scope="module")
def cartwheel():
    return registry.load("cartwheel")


def _redis_store(prefix: str) -> RedisStore:
    try:
        return RedisStore(REDIS_URL, prefix=prefix)
    except StoreError as exc:
        pytest.skip(f"no Redis at {REDIS_URL}: {exc}")


@pytest.fixture(params=["file", "redis"])
def store_factory(request, tmp_path):
    """Makes stores sharing one backing (a folder, or a Redis key prefix unique to the test)."""
    prefix = f"racon-test-{uuid.uuid4().hex[:12]}:"
    made = []

    def make():
        s = (
            FileStore(tmp_path / "store", poll_s=0.1)
            if request.param == "file"
            else (_redis_store(prefix))
        )
        made.append(s)
        return s

    yield make
    for s in made:
        if isinstance(s, RedisStore):
            s.purge()
        s.close()


def test_put_load_list_delete_and_versions(store_factory, zombie, cartwheel):
    store = store_factory()
    info = store.put("style", zombie)
    assert (info.name, info.version, info.clips, info.layout) == ("style", 1, 476, "locomotion-v1")
    db, got = store.load("style")
    assert got == info and db.name == "style" and db.manifest["built_as"] == "zombie"
    np.testing.assert_array_equal(db.keys, zombie.keys)
    np.testing.assert_array_equal(db.qpos, zombie.qpos)
    with pytest.raises(DatabaseExists, match="'style' exists"):
        store.put("style", cartwheel)
    assert store.load("style")[0].num_clips == 476  # unchanged after the refusal
    assert store.put("style", cartwheel, replace=True).version == 2
    assert store.load("style")[0].num_clips == cartwheel.num_clips
    assert list(store.list()) == ["style"] and store.list()["style"].version == 2
    assert store.delete("style").version == 2
    assert store.list() == {}
    with pytest.raises(UnknownDatabase):
        store.load("style")
    with pytest.raises(UnknownDatabase):
        store.delete("style")
    # A registration after a deletion gets a newer version than anything served before.
    assert store.put("style", zombie).version >= 3


@pytest.mark.parametrize("name", ["../evil", "a/b", "", "UPPER", "x" * 65, ".hidden"])
def test_names_that_could_escape_the_store_are_refused(store_factory, zombie, name):
    store = store_factory()
    with pytest.raises(InvalidName):
        store.put(name, zombie)
    assert store.list() == {}


def test_blobs_round_trip_and_pickles_are_refused(zombie):
    again = decode_database(encode_database(zombie))
    np.testing.assert_array_equal(again.keys, zombie.keys)
    assert again.manifest == zombie.manifest
    buf = io.BytesIO()
    np.savez(buf, qpos=np.array([{"evil": 1}], dtype=object))
    with pytest.raises(DatabaseError, match="unreadable"):
        decode_database(buf.getvalue())
    with pytest.raises(DatabaseError):
        decode_database(b"not an npz")


def _wait_for(predicate, timeout=5.0):
    start = time.perf_counter()
    while time.perf_counter() - start < timeout:
        if predicate():
            return time.perf_counter() - start
        time.sleep(0.02)
    raise AssertionError("condition not met in time")


def test_replicas_converge_within_2_s_and_a_replica_that_was_down_catches_up(
    store_factory, zombie, cartwheel
):
    writer = store_factory()
    a, b = LocalRetriever(), LocalRetriever()
    fa = StoreFollower(store_factory(), a, poll_s=0.5).start()
    fb = StoreFollower(store_factory(), b, poll_s=0.5).start()
    try:
        t0 = time.perf_counter()
        writer.put("zombie", zombie)
        _wait_for(lambda: "zombie" in a and "zombie" in b)
        assert time.perf_counter() - t0 < 2.0
        q = zombie.keys[:20]
        assert (a.retrieve("zombie", q).ids == b.retrieve("zombie", q).ids).all()
        # Replica b goes down; meanwhile a new version and a new database are registered.
        fb.stop()
        writer.put("zombie", cartwheel, replace=True)
        writer.put("cartwheel", cartwheel)
        _wait_for(lambda: "cartwheel" in a and a.entry("zombie").version == 2)
        assert b.entry("zombie").version == 1 and "cartwheel" not in b
        # It comes back (a new process would start empty: a fresh retriever) and catches up.
        b2 = LocalRetriever()
        fb2 = StoreFollower(store_factory(), b2, poll_s=0.5).start()
        try:
            assert b2.names() == ["cartwheel", "zombie"] and b2.entry("zombie").version == 2
            writer.delete("cartwheel")
            _wait_for(lambda: "cartwheel" not in a and "cartwheel" not in b2, timeout=2.0)
        finally:
            fb2.stop()
    finally:
        fa.stop()
        fb.stop()


def test_one_unreadable_database_does_not_stop_the_others(tmp_path, zombie):
    store = FileStore(tmp_path / "s")
    store.put("good", zombie)
    store.put("bad", zombie)
    (tmp_path / "s" / "bad" / "v000001" / "arrays.npz").write_bytes(b"garbage")
    r = LocalRetriever()
    follower = StoreFollower(store, r)
    follower.sync_once()
    assert r.names() == ["good"] and "bad" in follower.errors
