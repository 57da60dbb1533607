"""The routes of `companion web` (Starlette).

Pages (static HTML and scripts from ``static/``, filled in by the browser from the API):
``/`` the live page, ``/flights`` the flights table, ``/flights/<name>`` one flight.

API (JSON; ``docs/web.md``): ``/api/status``, ``/api/events`` (server-sent events),
``/api/flights``, ``/api/flights/<name>`` (the `logs show` summary), ``.../series`` (chart
data), and the downloads ``.../csv``, ``.../sidecar``, ``.../parquet``.
"""

from __future__ import annotations

import importlib.util
import logging
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.background import BackgroundTask
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from companion_core import __version__
from companion_core.logs.model import LogError, MissingExtraError
from companion_core.web.flights import Flight, Flights, public_log, remove_scratch
from companion_core.web.guard import Guard
from companion_core.web.live import LiveHub
from companion_core.web.settings import WebSettings

log = logging.getLogger("companion.web")

STATIC = Path(__file__).with_name("static")
NO_STORE = {"cache-control": "no-store"}


def parquet_available() -> bool:
    return importlib.util.find_spec("pyarrow") is not None


def _json(data: Any, status: int = 200) -> JSONResponse:
    return JSONResponse(data, status_code=status, headers=NO_STORE)


class _Pages(StaticFiles):
    """Static files that the browser revalidates (an upgrade changes them in place)."""

    def file_response(self, *args: Any, **kwargs: Any) -> Response:
        response = super().file_response(*args, **kwargs)
        response.headers["cache-control"] = "no-cache"
        return response


def create_app(settings: WebSettings, *, background: bool = True) -> Any:
    """The ASGI application for ``settings``, wrapped in the :class:`Guard`."""
    flights = Flights(settings.log_directory, background=background)
    hub = LiveHub(settings.status_file, flights.signature,
                  max_listeners=settings.max_event_clients, namer=flights.name_for)

    def page(name: str) -> Any:
        async def endpoint(request: Request) -> Response:
            return FileResponse(STATIC / name, headers={"cache-control": "no-cache"})
        return endpoint

    def flight_of(request: Request) -> Flight:
        flight = flights.find(request.path_params["name"])
        if flight is None:
            raise HTTPException(404, "no such flight in the log directory")
        return flight

    async def flight_page(request: Request) -> Response:
        flight_of(request)
        return FileResponse(STATIC / "flight.html", headers={"cache-control": "no-cache"})

    async def status(request: Request) -> Response:
        return _json(hub.payload(hub.current()))

    async def events(request: Request) -> Response:
        if hub.full:
            return _json({"error": f"{hub.max_listeners} pages are open already"}, 503)
        listener = hub.join()
        return StreamingResponse(hub.stream(listener), media_type="text/event-stream",
                                 headers={"cache-control": "no-store",
                                          "x-accel-buffering": "no"})

    async def flight_list(request: Request) -> Response:
        rows = await run_in_threadpool(flights.listing)
        return _json({"schema": 1, "flights": rows, "parquet": parquet_available(),
                      "version": __version__})

    async def flight_summary(request: Request) -> Response:
        flight = flight_of(request)
        summary = await run_in_threadpool(flights.summary, flight)
        document = summary.to_json()
        document["log"] = public_log(summary.info, flight.name)
        document["parquet"] = parquet_available()
        return _json(document)

    async def flight_series(request: Request) -> Response:
        """Chart data; values only of ``?groups=a,b`` (default: the sensors), so a phone
        loads a MAVLink group's lines when its panel is opened."""
        flight = flight_of(request)
        data = await run_in_threadpool(flights.series, flight)
        asked = request.query_params.get("groups")
        wanted = ({c["group"] for c in data["columns"] if c["kind"] == "sensor"}
                  if asked is None else set(asked.split(",")))
        chosen = {c["name"] for c in data["columns"] if c["group"] in wanted}
        return _json({**data, "values": {k: v for k, v in data["values"].items()
                                         if k in chosen}})

    def download(which: str) -> Any:
        async def endpoint(request: Request) -> Response:
            flight = flight_of(request)
            try:
                opened = flights.open_file(flight, which)
            except FileNotFoundError:
                raise HTTPException(404, f"{flight.name} has no {which}") from None
            except OSError as exc:
                raise HTTPException(403, f"cannot read the {which}: {exc.strerror}") from None
            suffix, media = (".csv", "text/csv") if which == "csv" else (
                ".json", "application/json")
            return StreamingResponse(opened.chunks(), media_type=media, headers={
                "content-length": str(opened.size), "cache-control": "no-store",
                "content-disposition": f'attachment; filename="{flight.stem}{suffix}"'},
                background=BackgroundTask(opened.close))
        return endpoint

    async def parquet(request: Request) -> Response:
        flight = flight_of(request)
        path = await run_in_threadpool(flights.export_parquet, flight)
        return FileResponse(path, media_type="application/vnd.apache.parquet",
                            filename=f"{flight.stem}.parquet", headers=NO_STORE,
                            background=BackgroundTask(remove_scratch, path))

    async def not_found(request: Request, exc: Exception) -> Response:
        detail = getattr(exc, "detail", "not found")
        code = getattr(exc, "status_code", 404)
        return _json({"error": detail}, code)

    async def unreadable(request: Request, exc: Exception) -> Response:
        """A log that cannot be read (422), or a Parquet export without pyarrow (501)."""
        return _json({"error": str(exc)}, 501 if isinstance(exc, MissingExtraError) else 422)

    name = "{name:str}"
    routes = [
        Route("/", page("index.html"), methods=["GET"]),
        Route("/flights", page("flights.html"), methods=["GET"]),
        Route(f"/flights/{name}", flight_page, methods=["GET"]),
        Route("/api/status", status, methods=["GET"]),
        Route("/api/events", events, methods=["GET"]),
        Route("/api/flights", flight_list, methods=["GET"]),
        Route(f"/api/flights/{name}", flight_summary, methods=["GET"]),
        Route(f"/api/flights/{name}/series", flight_series, methods=["GET"]),
        Route(f"/api/flights/{name}/csv", download("csv"), methods=["GET"]),
        Route(f"/api/flights/{name}/sidecar", download("sidecar"), methods=["GET"]),
        Route(f"/api/flights/{name}/parquet", parquet, methods=["GET"]),
        Mount("/static", _Pages(directory=STATIC), name="static"),
    ]
    app = Starlette(routes=routes, exception_handlers={HTTPException: not_found,
                                                     LogError: unreadable})
    app.state.flights = flights
    app.state.hub = hub
    return Guard(app, password=settings.password, host=settings.host)
