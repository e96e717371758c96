"""The page's server: static files, and a WebSocket per browser for live data and requests.

It knows nothing of the bus: it is given ``snapshot()`` (what a new page is told first) and
``handle(request)`` (a page's request, run on a worker thread since it may wait seconds for
decision), and ``broadcast(messages)`` may be called from any thread. A page's sticks
(``SendSticks``, many a second) go to ``sticks(page, request)`` at once on the server's own
loop, with the page's number, and ``page_closed(page)`` says when its WebSocket has gone:
the page remote (``remote``) must know which page drives and when it went. aiohttp runs on an
event loop of its own thread. Each browser has a bounded queue: a page that cannot keep up
loses its oldest messages (counted), never the service's memory or the other pages' pace.
"""

from __future__ import annotations

import asyncio
import itertools
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal
from urllib.parse import urlsplit

import msgspec
from aiohttp import WSMsgType, web

from runtime.logging import EventLogger
from schemas.base import Name, Vector2, Vector3
from services.gcs.live import PageMessage, page_message

STATIC_DIR = Path(__file__).resolve().parent / "static"
START_TIMEOUT_S = 10.0
PAGE_AT = "page at "
"""How the gcs status detail starts: the page's URL follows (``make demo`` prints it)."""


def page_url(status_detail: str) -> str | None:
    """The page's URL from the gcs service's status detail, None before it serves."""
    if not status_detail.startswith(PAGE_AT):
        return None
    return status_detail.removeprefix(PAGE_AT).split()[0]


VehicleChoice = Literal[""] | Name


class VehicleRequest(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Every request names the vehicle the operator picked (``vehicle``; "" = the one this
    ground station serves): one for another vehicle is refused, not sent to this one."""

    vehicle: VehicleChoice = ""


class PlanGoal(VehicleRequest, frozen=True, kw_only=True, tag="plan", tag_field="request"):
    """The page asks decision's plan from the vehicle to ``goal_m`` (drawn, not run)."""

    goal_m: Vector3


class SendMission(VehicleRequest, frozen=True, kw_only=True, tag="mission", tag_field="request"):
    """The page sends a mission through the waypoints (world metres), in order."""

    waypoints_m: Annotated[list[Vector3], msgspec.Meta(min_length=1, max_length=100)]


class ChooseMode(VehicleRequest, frozen=True, kw_only=True, tag="mode", tag_field="request"):
    """One click: ask control's mode gate for a mode."""

    mode: Literal["autonomous", "manual", "hold"]


class AddNoGoArea(VehicleRequest, frozen=True, kw_only=True, tag="no_go", tag_field="request"):
    """The operator drew a no-go rectangle from ``corner_m`` to ``opposite_m`` (world metres,
    x and y, any two opposite corners): decision keeps the mission out of it."""

    corner_m: Vector2
    opposite_m: Vector2


class ClearNoGoAreas(
    VehicleRequest, frozen=True, kw_only=True, tag="clear_no_go", tag_field="request"
):
    """The operator removes every no-go area."""


Stick = Annotated[float, msgspec.Meta(ge=-1.0, le=1.0)]
Pedal = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]


class SendSticks(VehicleRequest, frozen=True, kw_only=True, tag="sticks", tag_field="request"):
    """The page's remote in manual: raw stick positions (before the gateway's dead band and
    expo) of the functions of its ``flight`` position; unsent ones are centred."""

    flight: Literal["ground", "air"] = "ground"
    throttle: Pedal = 0.0
    brake: Pedal = 0.0
    steering: Stick = 0.0
    roll: Stick = 0.0
    pitch: Stick = 0.0
    yaw: Stick = 0.0
    climb: Stick = 0.0


PageRequest = PlanGoal | SendMission | ChooseMode | AddNoGoArea | ClearNoGoAreas | SendSticks
Handler = Callable[[PageRequest], list[PageMessage]]
SticksHandler = Callable[[int, SendSticks], list[PageMessage]]
"""A page's sticks (its number, the request) -> messages for that page (a refusal)."""


def decode_request(text: str) -> PageRequest:
    """A page's request; ``ValueError`` naming the problem when it is not one."""
    try:
        return msgspec.json.decode(text, type=PageRequest)
    except (msgspec.ValidationError, msgspec.DecodeError) as error:
        raise ValueError(f"bad request from the page: {error}") from None


def is_same_origin(origin: str | None, host: str | None) -> bool:
    """True when a WebSocket's ``Origin`` is the page's own host (or absent: not a browser).

    A page from another site open in the operator's browser must not command the vehicle
    through the loopback port (cross-site WebSocket hijacking)."""
    if origin is None:
        return True
    return host is not None and urlsplit(origin).netloc == host


class PageServer:
    """Serves ``static/`` and ``/live`` on ``host``:``port`` from its own thread."""

    def __init__(
        self,
        snapshot: Callable[[], PageMessage],
        handle: Handler,
        sticks: SticksHandler,
        page_closed: Callable[[int], None],
        queue_length: int,
        log: EventLogger,
    ) -> None:
        self._snapshot = snapshot
        self._handle = handle
        self._sticks = sticks
        self._page_closed = page_closed
        self._page_numbers = itertools.count(1)
        self._queue_length = queue_length
        self._log = log
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopped: asyncio.Event | None = None
        self._queues: set[asyncio.Queue[str]] = set()
        self._requests: set[asyncio.Task[None]] = set()
        """The page requests being answered (the loop keeps only weak references to tasks)."""
        self._thread: threading.Thread | None = None
        self._counter_lock = threading.Lock()
        self._counters = {"page_messages_sent": 0, "page_messages_dropped": 0, "pages": 0}
        self.port = 0

    def start(self, host: str, port: int) -> int:
        """Serve on ``host``:``port`` (0: a free port); return the port once it listens."""
        ready = threading.Event()
        failure: list[BaseException] = []

        def run() -> None:
            try:
                asyncio.run(self._serve(host, port, ready))
            except BaseException as error:  # reported to start(), which raises it
                failure.append(error)
                ready.set()

        self._thread = threading.Thread(target=run, name="gcs-web", daemon=True)
        self._thread.start()
        if not ready.wait(START_TIMEOUT_S):
            raise RuntimeError(f"the page server did not start within {START_TIMEOUT_S} s")
        if failure:
            raise OSError(f"cannot serve the page on {host}:{port}: {failure[0]}")
        return self.port

    async def _serve(self, host: str, port: int, ready: threading.Event) -> None:
        self._loop = asyncio.get_running_loop()
        self._stopped = asyncio.Event()
        application = web.Application()
        application.router.add_get("/", self._index)
        application.router.add_get("/live", self._live)
        application.router.add_static("/static/", STATIC_DIR)
        runner = web.AppRunner(application, access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, host, port)
        await site.start()
        self.port = int(runner.addresses[0][1])
        ready.set()
        try:
            await self._stopped.wait()
        finally:
            await runner.cleanup()

    def close(self) -> None:
        """Stop serving and end the thread."""
        if self._loop is not None and self._stopped is not None:
            self._loop.call_soon_threadsafe(self._stopped.set)
        if self._thread is not None:
            self._thread.join(START_TIMEOUT_S)

    def broadcast(self, messages: list[PageMessage]) -> None:
        """Send ``messages`` to every page (from any thread)."""
        if not messages or self._loop is None:
            return
        texts = [msgspec.json.encode(message).decode() for message in messages]
        try:
            self._loop.call_soon_threadsafe(self._fan_out, texts)
        except RuntimeError:  # the loop has closed: the service is stopping
            pass

    def _fan_out(self, texts: list[str]) -> None:
        for queue in self._queues:
            for text in texts:
                if queue.full():
                    queue.get_nowait()
                    self._count("page_messages_dropped")
                queue.put_nowait(text)

    def _count(self, name: str, amount: int = 1) -> None:
        with self._counter_lock:
            self._counters[name] += amount

    def counters(self) -> dict[str, int]:
        """Page messages sent and dropped, pages connected (for the status heartbeat)."""
        with self._counter_lock:
            return dict(self._counters)

    async def _index(self, _request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC_DIR / "index.html")

    async def _live(self, request: web.Request) -> web.StreamResponse:
        if not is_same_origin(request.headers.get("Origin"), request.host):
            raise web.HTTPForbidden(text="cross-origin WebSocket refused")
        socket = web.WebSocketResponse(heartbeat=10.0)
        await socket.prepare(request)
        queue: asyncio.Queue[str] = asyncio.Queue(self._queue_length)
        queue.put_nowait(msgspec.json.encode(self._snapshot()).decode())
        self._queues.add(queue)
        self._count("pages")
        page = next(self._page_numbers)
        sender = asyncio.create_task(self._send(socket, queue))
        try:
            async for incoming in socket:
                if incoming.type == WSMsgType.TEXT:
                    task = asyncio.create_task(self._answer(incoming.data, queue, page))
                    self._requests.add(task)
                    task.add_done_callback(self._requests.discard)
        finally:
            self._page_closed(page)
            self._queues.discard(queue)
            self._count("pages", -1)
            sender.cancel()
        return socket

    def _tell(self, queue: asyncio.Queue[str], messages: list[PageMessage]) -> None:
        for message in messages:
            if queue.full():
                queue.get_nowait()
                self._count("page_messages_dropped")
            queue.put_nowait(msgspec.json.encode(message).decode())

    async def _send(self, socket: web.WebSocketResponse, queue: asyncio.Queue[str]) -> None:
        while not socket.closed:
            text = await queue.get()
            try:
                await socket.send_str(text)
            except ConnectionError:
                return
            self._count("page_messages_sent")

    async def _answer(self, text: str, queue: asyncio.Queue[str], page: int) -> None:
        """Run a page's request on a worker thread; its messages go to every page, a bad
        request's error (and refused sticks) to the page that sent it. Sticks are taken at
        once, on this loop: they are many and quick."""
        try:
            request = decode_request(text)
        except ValueError as error:
            self._tell(queue, [page_message("error", {"detail": str(error)})])
            return
        if isinstance(request, SendSticks):
            self._tell(queue, self._sticks(page, request))
            return
        loop = asyncio.get_running_loop()
        try:
            messages: list[dict[str, Any]] = await loop.run_in_executor(None, self._handle, request)
        except Exception as error:  # a bug in a handler: the page hears of it, the server lives
            self._log.error("page request failed", request=text[:200], exc_info=True)
            messages = [page_message("error", {"detail": f"{type(error).__name__}: {error}"})]
        self.broadcast(messages)
