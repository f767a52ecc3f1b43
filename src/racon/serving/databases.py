"""Databases registered at run time (``POST /databases``), offered to a running controller.

The controller follows the retriever's store (``racon.retrieval.store``: the same Redis
prefix or folder), not the retriever service. The store is the registry's source of truth
(docs/retriever.md, *Stores and replicas*), and it holds each database's frames, which the
controller needs to stitch the clips it retrieves; the retriever's gRPC API answers clip
ids only. So a controller follows the store like one more replica (``racon.retrieval.sync``
does the same for retrievers), with one difference: with a remote retriever a database is
offered only once that retriever serves the same version, so the clip ids it answers index
the frames this controller holds. With the in-process retriever the follower builds the
index itself first.

Only names the controller does not serve yet are added. A newer version of a served name,
and a deletion, are logged and not applied: characters would hold frames of the old version
while the retriever answers ids of the new one.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Collection

from racon.database.clipdb import ClipDatabase, DatabaseError
from racon.retrieval.retriever import LocalRetriever, UnknownDatabase
from racon.retrieval.store import DatabaseStore, StoredInfo
from racon.serving.controller import Controller, DatabaseRefused, check_database

log = logging.getLogger(__name__)


class DatabaseFollower:
    def __init__(self, store: DatabaseStore, retriever, poll_s: float = 1.0) -> None:
        self.store = store
        self.retriever = retriever
        self.poll_s = poll_s
        self.known: dict[str, int] = {}  # served name -> the store version it stands for
        self.refused: dict[str, tuple[int, str]] = {}  # name -> (store version, why)
        self._noted: set[tuple[str, int, str]] = set()  # what was logged once already
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def new_databases(self, served: Collection[str]) -> list[ClipDatabase]:
        """The store's databases not in ``served`` (nor offered before) that can be served
        now: readable, in the controller's feature layout, and served by the retriever."""
        listing = self.store.list()
        out = []
        for name, info in listing.items():
            if name in served or name in self.known:
                # A name served from the search path stands for the store version seen first.
                kept = self.known.setdefault(name, info.version)
                if kept != info.version:
                    self._note(name, info.version, f"is stored; v{kept} is served until a restart")
                continue
            if self.refused.get(name, (0,))[0] == info.version:
                continue  # refused and logged; a new version is tried again
            db = self._prepare(name, info)
            if db is not None:
                self.known[name] = info.version
                out.append(db)
        for name in self.known.keys() - listing.keys():
            self._note(name, 0, "was deleted from the store; it is served until a restart")
        return out

    def _note(self, name: str, version: int, what: str, level: int = logging.WARNING) -> None:
        if (name, version, what) not in self._noted:
            self._noted.add((name, version, what))
            log.log(level, "database %s%s %s", name, f" v{version}" if version else "", what)

    def _refuse(self, name: str, version: int, why: str) -> None:
        self.refused[name] = (version, why)
        log.warning("database %s v%d not served: %s", name, version, why)

    def _prepare(self, name: str, info: StoredInfo) -> ClipDatabase | None:
        try:
            db, loaded = self.store.load(name)
        except UnknownDatabase:
            return None  # deleted meanwhile
        except DatabaseError as exc:
            self._refuse(name, info.version, str(exc))
            return None
        if loaded.version != info.version:
            return None  # replaced meanwhile: the next sync takes the new version
        try:
            check_database(db)
        except DatabaseRefused as exc:
            self._refuse(name, info.version, str(exc))
            return None
        if isinstance(self.retriever, LocalRetriever):
            self.retriever.register(name, db, version=info.version)
            return db
        try:
            remote = self.retriever.database(name)["version"]
        except (LookupError, ConnectionError):  # not there (yet), or unreachable
            remote = None
        if remote != info.version:  # the next sync looks again
            self._note(name, info.version, "is waiting for the retriever to serve it", logging.INFO)
            return None
        return db

    # --- following a running controller ---------------------------------------------------

    def sync_once(self, controller: Controller) -> list[str]:
        """Offer ``controller`` what is new in the store; returns the names it took."""
        added = []
        for db in self.new_databases(controller.database_names):
            try:
                controller.add_database(db)
            except DatabaseRefused as exc:
                self._refuse(db.name, self.known.pop(db.name), str(exc))
                continue
            log.info("database %s added: served from the next step", db.name)
            added.append(db.name)
        return added

    def start(self, controller: Controller) -> DatabaseFollower:
        self._thread = threading.Thread(
            target=self._run, args=(controller,), name="database-follower", daemon=True
        )
        self._thread.start()
        return self

    def _run(self, controller: Controller) -> None:
        while not self._stop.is_set():
            try:
                self.store.wait(self.poll_s)  # a change announced, or the poll interval
                if self._stop.is_set():
                    break
                self.sync_once(controller)
            except Exception:  # the store away: the next round catches up
                log.exception("database store sync failed; retrying")
                self._stop.wait(self.poll_s)

    def stop(self) -> None:
        self._stop.set()
        self.store.close()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
