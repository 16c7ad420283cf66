"""Simulated time: a discrete-event clock for the gateway, identify and the simulated rover, and an
in-memory transport that joins them.

The programs are written as loops that read a clock, wait for input with a timeout and sleep
(:class:`~.clock.Clock`). On the wall clock (:class:`~.clock.WallClock`) that is ``time.monotonic``
and ``select``; on a :class:`SimClock` every loop is an *actor* in a thread of its own, and
exactly one actor runs at a time: when the running one waits, the clock jumps to the earliest
moment at which some actor has something to do (its timeout ends, or input reaches it) and hands
over to that actor. Nothing waits for the wall clock, so a minute of driving takes as long as
its computation, and the run is the same every time whatever the machine's load: the order of
events depends only on the simulated times (ties: the order the actors were added).

:func:`memory_link_pair` joins two endpoints with a :class:`MemoryTransport` each: what one writes
reaches the other ``latency`` s later, as one datagram (UDP-like, the default) or as bytes of a
stream (TCP-like). A :data:`Wire` hook on a direction may change, drop, delay or add what goes
through, which is how tests put a fault on the wire between two real programs.
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "SimClock", "SimulationEnded", "SimulationError", "MemoryTransport", "memory_pair", "Wire",
]  # fmt: skip


class SimulationEnded(BaseException):
    """Raised in an actor still waiting when its simulation is closed (it unwinds the actor's loop)."""


class SimulationError(RuntimeError):
    """An actor failed, the simulation was used from outside its actors, or time stopped advancing."""


STALL_HANDOFFS = 100_000
"""Hand-overs at one simulated instant after which :meth:`SimClock.run` calls it a livelock (a loop
that waits for a time it never reaches): an error, instead of a test that never ends."""


@dataclass(eq=False)
class _Actor:
    name: str
    order: int
    target: Callable[[], Any]
    go: threading.Semaphore = field(default_factory=lambda: threading.Semaphore(0))
    thread: threading.Thread | None = None
    deadline: float = 0.0  # sim s at which it wants to run again
    waitable: Any = None  # a MemoryTransport whose input also wakes it
    started: bool = False
    done: bool = False
    result: Any = None
    error: BaseException | None = None
    killed: bool = False


class SimClock:
    """A discrete-event clock (s) whose actors run one at a time in simulated time.

    Parameters
    ----------
    start : float
        The clock's first reading, s.

    Notes
    -----
    :meth:`spawn` adds an actor (a function run in its own thread once :meth:`run` hands over
    to it); inside an actor, :meth:`monotonic`, :meth:`sleep` and :meth:`wait` are its clock.
    :meth:`at` schedules a callback in the scheduler (a test's event: a mode change, a signal).
    :meth:`run` advances until a condition holds, a time is reached, or no actor has anything
    left to do; :meth:`close` ends the actors still waiting by raising :class:`SimulationEnded`
    in them.
    """

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)
        self._actors: list[_Actor] = []
        self._order = itertools.count()
        self._timers: list[tuple[float, int, Callable[[], Any]]] = []
        self._yielded = threading.Semaphore(0)
        self._running: _Actor | None = None
        self._closing = False
        self.handoffs = 0
        """How many times an actor was resumed (a measure of the simulation's work)."""

    # -- the clock (inside actors; monotonic() anywhere) ----------------------------------------

    def monotonic(self) -> float:
        """The simulated time, s."""
        return self._now

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` of simulated time pass (only inside an actor)."""
        self._block(self._after(seconds), None)

    def _after(self, seconds: float) -> float:
        """now + seconds; a positive interval too small to change the time in floating point still passes
        (the next representable time), so a loop waiting for a deadline always reaches it."""
        if not seconds > 0.0:
            return self._now
        return max(self._now + seconds, math.nextafter(self._now, math.inf))

    def wait(self, waitable: Any, timeout: float) -> bool:
        """Wait up to ``timeout`` s for input on a :class:`MemoryTransport`; True when some is there."""
        if waitable.ready(self._now):
            return True  # input is here: no time passes, nobody else runs
        self._block(self._after(timeout), waitable)
        return bool(waitable.ready(self._now))

    def _block(self, deadline: float, waitable: Any) -> None:
        actor = self._running
        if actor is None or threading.current_thread() is not actor.thread:
            raise SimulationError("a SimClock waits only inside one of its actors (SimClock.spawn)")
        if actor.killed:
            raise SimulationEnded(actor.name)
        actor.deadline, actor.waitable = deadline, waitable
        self._yielded.release()
        actor.go.acquire()
        if actor.killed:
            raise SimulationEnded(actor.name)

    # -- the scheduler (outside the actors) ------------------------------------------------

    def spawn(self, target: Callable[[], Any], name: str = "actor") -> _Actor:
        """Add an actor: ``target()`` runs in its own thread from the current simulated time on."""
        actor = _Actor(name, next(self._order), target, deadline=self._now)

        def body() -> None:
            actor.go.acquire()
            try:
                if not actor.killed:
                    actor.result = actor.target()
            except SimulationEnded:
                pass
            except BaseException as error:  # reported by run()
                actor.error = error
            finally:
                actor.done = True
                self._yielded.release()

        actor.thread = threading.Thread(target=body, name=f"sim:{name}", daemon=True)
        actor.thread.start()
        self._actors.append(actor)
        return actor

    def at(self, when: float, callback: Callable[[], Any]) -> None:
        """Run ``callback()`` in the scheduler when the clock reaches ``when`` (s)."""
        heapq.heappush(self._timers, (float(when), next(self._order), callback))

    def _next(self) -> tuple[float, int, _Actor | None]:
        best: tuple[float, int, _Actor | None] = (float("inf"), 0, None)
        for actor in self._actors:
            if actor.done:
                continue
            when = actor.deadline
            if actor.waitable is not None:
                ready = actor.waitable.next_ready()
                if ready is not None:
                    when = min(when, max(ready, self._now))
            if (when, actor.order) < best[:2]:
                best = (when, actor.order, actor)
        if self._timers and (self._timers[0][0], self._timers[0][1]) < best[:2]:
            return self._timers[0][0], self._timers[0][1], None
        return best

    def run(
        self, until: float = float("inf"), stop: Callable[[], bool] | None = None, raise_errors: bool = True
    ) -> None:
        """Advance until ``stop()`` holds, the clock would pass ``until`` (s), or nothing is left to do.

        An exception an actor raised is raised here (``raise_errors``), after closing.
        """
        stalled, last = 0, self._now
        try:
            while stop is None or not stop():
                when, _, actor = self._next()
                if when == float("inf") or when > until:
                    if until != float("inf"):
                        self._now = max(self._now, until)
                    break
                self._now = max(self._now, when)
                stalled = stalled + 1 if self._now == last else 0
                last = self._now
                if stalled > STALL_HANDOFFS:
                    name = actor.name if actor is not None else "a callback"
                    raise SimulationError(
                        f"simulated time stopped at {self._now!r} s: {stalled} hand-overs without advancing "
                        f"(last: {name}); a loop waits for a time it never reaches"
                    )
                if actor is None:
                    _, _, callback = heapq.heappop(self._timers)
                    callback()
                    continue
                self._resume(actor)
                if actor.error is not None and raise_errors:
                    raise SimulationError(f"actor {actor.name!r} failed: {actor.error!r}") from actor.error
        except BaseException:
            self.close()
            raise

    def _resume(self, actor: _Actor) -> None:
        self.handoffs += 1
        self._running = actor
        actor.go.release()
        self._yielded.acquire()
        self._running = None

    def close(self) -> None:
        """End every actor still waiting (SimulationEnded is raised in it); wait for their threads."""
        if self._closing:
            return
        self._closing = True
        for actor in self._actors:
            if actor.done:
                continue
            actor.killed = True
            self._resume(actor)
            # an actor that catches SimulationEnded and waits again is ended by the next raise
            while not actor.done:
                self._resume(actor)
        for actor in self._actors:
            if actor.thread is not None:
                actor.thread.join(timeout=5.0)

    def __enter__(self) -> SimClock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


Wire = Callable[[bytes, float], "list[tuple[float, bytes]] | None"]
"""A hook on one direction of a memory pair: (bytes written, sim time) -> what to deliver instead,
as (delay s, bytes) pairs, or None to deliver it as written."""


class MemoryTransport:
    """One end of an in-memory byte channel on a :class:`SimClock` (see :func:`memory_pair`).

    Has the shape of the transports in :mod:`.transport`: :meth:`read` (what has arrived: one
    datagram, or every byte of a stream that arrived; ``b""`` when nothing has, None once the
    peer closed a stream), :meth:`write`, :meth:`close`; :meth:`ready` and :meth:`next_ready`
    are what the clock waits on.
    """

    def __init__(self, clock: SimClock, datagrams: bool, latency: float, name: str) -> None:
        self.clock = clock
        self.datagrams = datagrams
        self.latency = latency
        self.name = name
        self.peer: MemoryTransport | None = None
        self.wire: Wire | None = None
        """The hook on what this end writes (see :data:`Wire`)."""
        self._inbox: list[tuple[float, int, bytes]] = []
        self._count = itertools.count()
        self._closed = False
        self._peer_closed_at: float | None = None
        self._last_delivery = -math.inf
        self.written = 0
        """Bytes written by this end."""

    def deliver(self, data: bytes, delay: float = 0.0) -> None:
        """Put ``data`` in this end's input, ``delay`` s from now (a test's injection).

        On a stream, bytes keep their order (as TCP's): nothing is delivered before what was put
        in earlier, whatever its delay.
        """
        when = self.clock.monotonic() + delay
        if not self.datagrams:
            when = max(when, self._last_delivery)
            self._last_delivery = when
        heapq.heappush(self._inbox, (when, next(self._count), bytes(data)))

    def ready(self, now: float) -> bool:
        return bool(self._inbox and self._inbox[0][0] <= now) or self._gone(now)

    def next_ready(self) -> float | None:
        times = []
        if self._inbox:
            times.append(self._inbox[0][0])
        if self._peer_closed_at is not None and not self.datagrams:
            times.append(self._peer_closed_at)
        return min(times) if times else None

    def _gone(self, now: float) -> bool:
        return (
            not self.datagrams and self._peer_closed_at is not None and now >= self._peer_closed_at
            and not self._inbox
        )  # fmt: skip

    def read(self) -> bytes | None:
        now = self.clock.monotonic()
        if self._closed:
            raise OSError("read on a closed memory transport")
        if not (self._inbox and self._inbox[0][0] <= now):
            return None if self._gone(now) else b""
        if self.datagrams:
            return heapq.heappop(self._inbox)[2]
        chunks = []
        while self._inbox and self._inbox[0][0] <= now:
            chunks.append(heapq.heappop(self._inbox)[2])
        return b"".join(chunks)

    def write(self, data: bytes) -> None:
        self.written += len(data)
        peer = self.peer
        if self._closed or peer is None or peer._closed:
            return  # a datagram to nobody, or a stream whose peer left: lost
        out = self.wire(bytes(data), self.clock.monotonic()) if self.wire is not None else None
        for delay, chunk in out if out is not None else [(0.0, bytes(data))]:
            peer.deliver(chunk, self.latency + delay)

    def fileno(self) -> int:
        raise OSError(f"{self.name} is an in-memory transport: wait on it with its SimClock")

    def local_address(self) -> tuple[str, int]:
        raise OSError(f"{self.name} is an in-memory transport, not a socket")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.peer is not None:
            self.peer._peer_closed_at = self.clock.monotonic() + self.latency


def memory_pair(
    clock: SimClock, latency: float = 0.0, datagrams: bool = True, names: tuple[str, str] = ("a", "b")
) -> tuple[MemoryTransport, MemoryTransport]:
    """Two joined :class:`MemoryTransport` ends; bytes take ``latency`` s each way."""
    a = MemoryTransport(clock, datagrams, latency, names[0])
    b = MemoryTransport(clock, datagrams, latency, names[1])
    a.peer, b.peer = b, a
    return a, b
