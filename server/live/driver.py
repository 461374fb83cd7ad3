"""The one asyncio task that pumps the engine, and its supervision.

:func:`drive` wakes when the engine's earliest item is due (or earlier, when a new
item is scheduled before it) and calls :meth:`LiveEngine.pump`. The task is
supervised: an exception the engine cannot confine to one message ends the
scheduler through :meth:`LiveEngine.fail` (logged with its traceback, every arm
holding, every socket told), so ``/health`` reports ``error`` (503) and every call
that needs the engine gets 503 ``engine_failed``; a task that ends any other way
than by cancellation is treated the same (:func:`on_driver_done`).
"""

from __future__ import annotations

import asyncio
import logging
import math

from mmteleop.server.live.state import LiveState

logger = logging.getLogger("mmteleop.server")


async def drive(state: LiveState) -> None:
    """Pump the engine whenever its earliest item is due (one task for everything)."""
    loop = asyncio.get_running_loop()
    eng = state.engine

    def on_schedule(t: float) -> None:
        if t < state.wake_at and state.wake is not None and not state.wake.done():
            state.wake.set_result(None)

    eng.on_schedule = on_schedule
    try:
        while eng.failure is None:
            eng.pump(state.now())
            if eng.failure is not None:
                break
            delay = eng.next_due() - state.now()
            if delay <= 0:
                await asyncio.sleep(0)
                continue
            fut: asyncio.Future[None] = loop.create_future()
            state.wake, state.wake_at = fut, eng.next_due()
            handle = loop.call_later(min(delay, 1.0), _resolve, fut)
            try:
                await fut
            finally:
                handle.cancel()
                state.wake, state.wake_at = None, math.inf
    except asyncio.CancelledError:
        raise
    except Exception as err:  # the driver's own plumbing failed: same as a failed item
        eng.fail(err, "driver")
    finally:
        eng.on_schedule = None
    if eng.failure is not None:
        f = eng.failure
        logger.error("engine failed at t = %.3f s in %s: %s\n%s", f.t, f.where, f.error,
                     f.traceback)  # fmt: skip


def on_driver_done(state: LiveState, task: asyncio.Task[None]) -> None:
    """Done-callback of the driver task: an end other than cancellation is a failure."""
    if task.cancelled():
        return
    err = task.exception()
    if err is not None:
        state.engine.fail(err, "driver task")
    elif state.engine.failure is None and not state.stopping:
        state.engine.fail(RuntimeError("the driver task ended"), "driver task")


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)
