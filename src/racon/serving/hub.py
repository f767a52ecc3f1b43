"""The controller's 30 Hz clock and its streams, on one asyncio loop (no gRPC here).

:class:`ControllerHub` runs the clock: at each scheduled time it runs one
:meth:`Controller.tick` on a dedicated worker thread (MuJoCo and torch release the GIL, so
the loop keeps serving streams meanwhile) and publishes the frames into the sessions.
The schedule is fixed (``t0 + k / 30``): frame k is due at its scheduled time, so its step
starts a little before it, by about what recent steps took (:func:`step_lead`), and the
frame is ready when due rather than one step time late. A step that starts late is
measured, and when the clock falls more than a period behind the missed steps are skipped,
not bunched.

:meth:`ControllerHub.drive` is a stream: an async generator around one
:class:`~racon.serving.session.Session`. It opens the session with the first goal, applies
later goals as they arrive (a bad one becomes an error event on this stream), and yields
whatever the session's mailbox holds: the latest frame only.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import AsyncIterator, Iterable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from racon.rl.checkpoint import Policy
from racon.runtime.gc_pauses import GcPauseRecorder
from racon.serving.controller import Controller, ShuttingDown
from racon.serving.goals import GoalError, GoalInput
from racon.serving.metrics import ControllerMetrics
from racon.serving.published import PolicyFeed, PublishedVersion
from racon.serving.session import ErrorEvent, Frame, Session
from racon.serving.sim_process import SimulationLost

log = logging.getLogger(__name__)


def step_lead(recent_step_s: Iterable[float], period_s: float) -> float:
    """How long before its schedule the next step should start: the 90th percentile of the
    recent step times, at most half a period (a slow step must not eat the next period)."""
    steps = sorted(recent_step_s)
    if not steps:
        return 0.0
    return min(steps[int(0.9 * (len(steps) - 1))], 0.5 * period_s)


def file_stamp(path: Path) -> tuple[int, int] | None:
    """(modification time in ns, size) of ``path``, or None where it cannot be read."""
    try:
        st = Path(path).stat()
    except OSError:
        return None
    return st.st_mtime_ns, st.st_size


class ControllerHub:
    def __init__(
        self,
        controller: Controller,
        metrics: ControllerMetrics | None = None,
        first_goal_timeout_s: float = 10.0,
        step_lead: bool = True,
        gc_pauses: GcPauseRecorder | None = None,
    ) -> None:
        self.controller = controller
        self.gc_pauses = gc_pauses
        self.step_lead = step_lead
        self.metrics = metrics or ControllerMetrics()
        self.first_goal_timeout_s = first_goal_timeout_s
        self.period_s = 1.0 / controller.control_hz
        self._executor = ThreadPoolExecutor(1, thread_name_prefix="racon-step")
        self._wakers: dict[str, asyncio.Event] = {}
        self._stopped = False
        # Set when the characters can no longer be stepped (the simulation process ended):
        # the hub stops, running streams end with the reason, and the server stops serving.
        self.failure = ""
        self.failed = asyncio.Event()
        self._task: asyncio.Task | None = None
        self._watch_task: asyncio.Task | None = None
        self._feed_task: asyncio.Task | None = None
        self._feed_error = ""  # logged once until the registry answers again
        self.last_result = None
        self._recent_step_s: deque[float] = deque(maxlen=60)  # the last 2 s of steps

    # --- the clock -----------------------------------------------------------------------

    async def start(self) -> None:
        self._task = asyncio.create_task(self._run(), name="racon-controller-clock")

    async def stop(self) -> None:
        """Open no more sessions, stop the clock, end every stream cleanly."""
        self._stopped = True
        self.controller.shut_down()
        for task in (self._task, self._watch_task, self._feed_task):
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
        for event in self._wakers.values():
            event.set()
        self._executor.shutdown(wait=True)

    @property
    def stopped(self) -> bool:
        return self._stopped

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        m, period = self.metrics, self.period_s
        unix_offset = time.time() - time.monotonic()
        due = time.monotonic()
        failure = ""
        while not self._stopped:
            start = due - step_lead(self._recent_step_s, period) if self.step_lead else due
            delay = start - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            m.tick_lateness_seconds.observe(max(0.0, time.monotonic() - start))
            try:
                result = await loop.run_in_executor(
                    self._executor, self.controller.tick, due, due + unix_offset
                )
            except SimulationLost as exc:
                self._fail(str(exc))
                return
            except Exception as exc:
                if str(exc) != failure:  # a lasting failure is logged once, not 30 times a second
                    log.exception("control step failed")
                failure = str(exc)
            else:
                failure = ""
                self._recent_step_s.append(result.step_s)
                self._publish(result)
            due += period
            behind = time.monotonic() - due
            if behind > period:
                skipped = int(behind // period)
                due += skipped * period
                m.ticks_skipped.inc(skipped)

    def _fail(self, why: str) -> None:
        self.failure = why
        self._stopped = True
        for event in self._wakers.values():
            event.set()
        self.failed.set()

    def _publish(self, result) -> None:
        m = self.metrics
        self.last_result = result
        dropped = 0
        for session, frame in result.frames:
            before = session.frames_dropped
            session.publish(frame)
            dropped += session.frames_dropped - before
            waker = self._wakers.get(session.id)
            if waker is not None:
                waker.set()
        if dropped:
            m.frames_dropped.inc(dropped)
        m.step_seconds.observe(result.step_s)
        if self.gc_pauses is not None:
            m.observe_gc_pauses(self.gc_pauses.drain())
        m.sessions.set(result.active)
        m.retrievals.inc(result.retrievals)
        m.falls.inc(result.falls)
        if result.retrieval_error:
            m.retrieval_errors.inc()
            log.warning("retrieval failed: %s", result.retrieval_error)

    # --- policies ------------------------------------------------------------------------

    async def load_policy(self, path: str | Path) -> Policy:
        """Load a checkpoint off the loop; streams go on; a failure keeps the old policy."""
        return await self._load(str(path), self.controller.load_checkpoint, path)

    async def load_published(self, blob: bytes, source: str) -> Policy:
        """Load a published version's bytes, like :meth:`load_policy`."""
        return await self._load(source, self.controller.load_policy_bytes, blob, source)

    async def _load(self, what: str, load, *args) -> Policy:
        try:
            policy = await asyncio.to_thread(load, *args)
        except Exception as exc:
            self.metrics.policy_loads.labels("failed").inc()
            log.warning(
                "policy %s not loaded, still serving %s: %s",
                what,
                self.controller.status()["policy_version"],
                exc,
            )
            raise
        self.metrics.policy_loads.labels("loaded").inc()
        self.metrics.policy_generation.set(policy.generation)
        log.info("serving policy %s (generation %d)", policy.version, policy.generation)
        return policy

    def watch_checkpoint(
        self, path: Path, poll_s: float, served: tuple[int, int] | None = None
    ) -> None:
        """Load ``path`` whenever it changes (the trainer replaces it atomically).
        ``served``: the file's stamp (:func:`file_stamp`) when the policy serving now was
        loaded from it, so that version is not loaded a second time."""
        self._watch_task = asyncio.create_task(self._watch(Path(path), poll_s, served))

    async def _watch(self, path: Path, poll_s: float, seen: tuple[int, int] | None) -> None:
        while not self._stopped:
            stamp = file_stamp(path)
            if stamp is not None and stamp != seen:
                seen = stamp
                with contextlib.suppress(Exception):
                    await self.load_policy(path)
            await asyncio.sleep(poll_s)

    async def follow_published(self, feed: PolicyFeed, poll_s: float) -> None:
        """Serve the newest version ``feed`` holds now, then each one published later."""
        seen = await self._load_newest(feed, None)
        self._feed_task = asyncio.create_task(self._follow(feed, poll_s, seen))

    async def _load_newest(
        self, feed: PolicyFeed, seen: PublishedVersion | None
    ) -> PublishedVersion | None:
        """Load the newest version unless it is ``seen``; returns the one now seen. Each
        version is tried once: one that does not load is not retried (the old one serves)."""
        try:
            newest = await asyncio.to_thread(feed.latest)
            if newest is None or newest == seen:
                self._feed_error = ""
                return seen
            blob = await asyncio.to_thread(feed.fetch, newest)
        except Exception as exc:  # Redis away or mid-change: the next wake tries again
            if str(exc) != self._feed_error:
                self._feed_error = str(exc)
                log.warning("policy registry of run '%s': %s", feed.run, exc)
            return seen
        self._feed_error = ""
        with contextlib.suppress(Exception):  # logged and counted by _load
            await self.load_published(blob, newest.key)
        return newest

    async def _follow(self, feed: PolicyFeed, poll_s: float, seen) -> None:
        while not self._stopped:
            await asyncio.to_thread(feed.wait, poll_s)
            seen = await self._load_newest(feed, seen)

    # --- streams -------------------------------------------------------------------------

    async def drive(self, goals: AsyncIterator[GoalInput]) -> AsyncIterator[Frame | ErrorEvent]:
        """One character: goals in, frames and error events out.

        Raises GoalError for a bad (or missing) first goal, NoFreeSlot when the controller
        is full and ShuttingDown after :meth:`stop`; a bad later goal is yielded as an
        ErrorEvent. The stream ends when the hub stops or the consumer closes it, and with
        ShuttingDown, naming the reason, when the characters can no longer be stepped.
        """
        if self._stopped:
            raise ShuttingDown(self.failure or "the controller is shutting down")
        it = goals.__aiter__()
        try:
            first = await asyncio.wait_for(anext(it), self.first_goal_timeout_s)
        except StopAsyncIteration:
            return
        except TimeoutError:
            raise GoalError(f"no first goal within {self.first_goal_timeout_s:g} s") from None
        try:
            session = self.controller.open(first)
        except GoalError as exc:
            self.metrics.goal_errors.labels(exc.kind).inc()
            raise
        waker = asyncio.Event()
        self._wakers[session.id] = waker
        reader = asyncio.create_task(self._read(session, it, waker))
        try:
            while True:
                if session.pending():
                    for item in session.take():
                        if isinstance(item, Frame):
                            self._sent(item)
                        yield item
                    continue
                if self._stopped:
                    if self.failure:  # not a clean end: the client should know why
                        raise ShuttingDown(self.failure)
                    return
                waker.clear()
                await waker.wait()
        finally:
            reader.cancel()
            self._wakers.pop(session.id, None)
            self.controller.close(session)

    def _sent(self, frame: Frame) -> None:
        m = self.metrics
        m.frame_lateness_seconds.observe(max(0.0, time.monotonic() - frame.scheduled_monotonic_s))
        m.frames_sent.inc()

    async def _read(self, session: Session, it: AsyncIterator[GoalInput], waker: asyncio.Event):
        try:
            async for inp in it:
                try:
                    session.update(inp)
                except GoalError as exc:
                    self.metrics.goal_errors.labels(exc.kind).inc()
                    session.refuse(exc)
                    waker.set()
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # the client went away; the frame loop notices on its own
            log.debug("session %s: goal stream ended: %s", session.id, exc)
