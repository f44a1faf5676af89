"""Big answers are computed and encoded off the event loop.

A route that returns a dict has FastAPI walk and encode it on the loop: for a 361 x 361
state map or a 1000-cycle preview that held the loop 160 ms here, in which no e-stop was
served. ``json_off_loop`` does both in a worker thread and hands the loop finished bytes.
Such work still holds the GIL while it runs, so the loop gets its turn every switch
interval (5 ms) instead of after the whole computation; one runs at a time, so two big
requests do not take two shares of the GIL from the loop and the IMU readers
(tests/e2e/test_loop_lag.py).

    return await json_off_loop(plan.to_dict)
"""

from __future__ import annotations

import asyncio
import threading
from typing import Any, Callable

from fastapi.responses import JSONResponse

_ONE_AT_A_TIME = threading.Lock()


async def json_off_loop(make: Callable[..., Any], *args: Any) -> JSONResponse:
    """``make(*args)`` and its JSON encoding, in a worker thread (plain JSON types only)."""
    def job() -> JSONResponse:
        with _ONE_AT_A_TIME:
            return JSONResponse(make(*args))

    return await asyncio.to_thread(job)
