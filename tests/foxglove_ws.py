"""A WebSocket client's first step against the live view's server (Foxglove's protocol,
runlog.live.SUBPROTOCOL), shared by the live-view and control-panel tests."""

from __future__ import annotations

import asyncio

CONNECT_TRIES = 600          # x 50 ms: the server starts only after the world is built
CONNECT_RETRY_S = 0.05


async def connect(port: int):
    """A client connected to the live view on ``port`` of this machine, waiting for it to start."""
    import websockets

    from rain_twin.runlog.live import SUBPROTOCOL

    for _ in range(CONNECT_TRIES):
        try:
            return await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None)
        except OSError:
            await asyncio.sleep(CONNECT_RETRY_S)
    raise TimeoutError(f"no server on port {port}")


class ThreadedClient:
    """A client that runs its ``_run()`` coroutine on its own thread; an exception it raises is
    kept in ``error`` for the test to report. Subclasses set their state, then call start()."""

    error: BaseException | None = None

    def start(self) -> None:
        import threading
        self.thread = threading.Thread(target=self._main, daemon=True)
        self.thread.start()

    def _main(self) -> None:
        try:
            asyncio.run(self._run())
        except BaseException as exc:  # noqa: BLE001 -- reported by the test
            self.error = exc

    async def _run(self) -> None:
        raise NotImplementedError
