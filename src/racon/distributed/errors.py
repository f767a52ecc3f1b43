"""The exceptions of the trainer service, shared by the coordinator, the codec, the
servicer (which turns them into status codes) and the client (which turns them back)."""

from __future__ import annotations


class UnknownWorker(KeyError):
    """No worker with this id (never registered, left, or dropped after a deadline)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "unknown worker"


class TrainerFull(RuntimeError):
    """The coordinator has ``max_workers`` workers already."""


class BadRequest(ValueError):
    """A request that cannot be served as asked (e.g. too many environments)."""


class BadRollout(ValueError):
    """A rollout payload the trainer cannot use; the message says why."""


class BadPolicy(ValueError):
    """Policy bytes that do not fit the worker's networks."""


class TrainerUnavailable(ConnectionError):
    """The trainer could not answer (unreachable, deadline exceeded, internal error)."""
