"""``contourfeed serve`` and ``contourfeed jobs submit|status|result``."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from models.errors import ContourfeedError
from service.cli._app import app, echo_json, user_errors

__all__ = ["serve", "jobs_app", "ServiceRequestError"]

jobs_app = typer.Typer(help="Submit batch jobs to a running service and fetch their results.",
                       no_args_is_help=True)
app.add_typer(jobs_app, name="jobs")

_FORMATS = {".ngc": "gcode", ".nc": "gcode", ".gcode": "gcode", ".tap": "gcode",
            ".dxf": "dxf", ".json": "json"}
_FINAL = {"succeeded", "failed", "cancelled"}

UrlOption = Annotated[
    str, typer.Option("--url", envvar="CONTOURFEED_URL", help="Base URL of the service.")
]
KeyOption = Annotated[
    str | None,
    typer.Option("--api-key", envvar="CONTOURFEED_API_KEY", help="API key of the service."),
]


class ServiceRequestError(ContourfeedError):
    """The service refused a request or could not be reached."""


@app.command()
@user_errors
def serve(
    host: Annotated[str, typer.Option(help="Interface to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.")] = 8000,
    log_level: Annotated[str, typer.Option(help="uvicorn log level.")] = "info",
) -> None:
    """Run the REST service (uvicorn) with the default model and the job store from settings.

    Configuration comes from CONTOURFEED_* variables (see service/settings.py):
    the job database (embedded SQLite under CONTOURFEED_DATA_DIR by default),
    the executor (threads, processes or a Dask scheduler), API keys, CORS.
    """
    import uvicorn

    uvicorn.run("service.app:create_app", factory=True, host=host, port=port,
                log_level=log_level, timeout_graceful_shutdown=10)


def _client(url: str, api_key: str | None) -> Any:
    import httpx

    headers = {"X-API-Key": api_key} if api_key else {}
    return httpx.Client(base_url=url, headers=headers, timeout=60.0)


#: How the service's query parameters are spelled on the command line (in its messages).
_CLI_SPELLING = {"?item=": "--item"}


def _call(url: str, api_key: str | None, method: str, path: str, **kwargs: Any) -> Any:
    """One request to the service; a 4xx/5xx answer raises :class:`ServiceRequestError`
    with its detail (query parameters it names spelled as this command's options)."""
    import httpx

    try:
        with _client(url, api_key) as client:
            response = client.request(method, path, **kwargs)
    except httpx.HTTPError as err:
        raise ServiceRequestError(f"cannot reach the service: {err}", file=url) from None
    if response.status_code >= 400:
        try:
            detail = response.json().get("detail")
        except ValueError:
            detail = response.text
        if isinstance(detail, str):
            for query, option in _CLI_SPELLING.items():
                detail = detail.replace(query, option)
        raise ServiceRequestError(f"HTTP {response.status_code}: {detail}", file=url + path)
    return response


def _toolpath(path: Path) -> dict[str, Any]:
    fmt = _FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ServiceRequestError(
            f"unknown toolpath extension {path.suffix!r}, expected one of {sorted(_FORMATS)}",
            file=str(path),
        )
    return {"format": fmt, "text": path.read_text(), "name": path.name}


@jobs_app.command("submit")
@user_errors
def jobs_submit(
    paths: Annotated[list[Path], typer.Argument(help="Toolpath files (.ngc, .dxf, .json).")],
    tolerance: Annotated[float | None, typer.Option("--tolerance", help="Contour tolerance, mm.")]
    = None,
    kind: Annotated[str, typer.Option(help="Job kind: optimize or path_info.")] = "optimize",
    model: Annotated[str | None, typer.Option(help="Model id.")] = None,
    machine_limits: Annotated[
        Path | None, typer.Option("--machine-limits", help="Limits JSON file.")
    ] = None,
    wait: Annotated[bool, typer.Option(help="Wait until the job finished.")] = False,
    url: UrlOption = "http://127.0.0.1:8000",
    api_key: KeyOption = None,
) -> None:
    """Submit one batch job with an item per toolpath file; prints the job (its id)."""
    items: list[dict[str, Any]] = []
    limits = json.loads(machine_limits.read_text()) if machine_limits else None
    for path in paths:
        item: dict[str, Any] = {"toolpath": _toolpath(path)}
        if kind == "optimize":
            if tolerance is None:
                raise ServiceRequestError("optimize jobs need --tolerance", field="tolerance")
            item["tolerance_mm"] = tolerance
            if limits is not None:
                item["limits"] = limits
            if model is not None:
                item["model"] = model
        items.append(item)
    status = _call(url, api_key, "POST", "/v1/jobs", json={"kind": kind, "items": items}).json()
    while wait and status["state"] not in _FINAL:
        time.sleep(1.0)
        status = _call(url, api_key, "GET", f"/v1/jobs/{status['id']}").json()
    echo_json(status)


@jobs_app.command("status")
@user_errors
def jobs_status(
    job_id: Annotated[str, typer.Argument(help="Job id.")],
    url: UrlOption = "http://127.0.0.1:8000",
    api_key: KeyOption = None,
) -> None:
    """Print a job's state, progress and per-item outcome."""
    echo_json(_call(url, api_key, "GET", f"/v1/jobs/{job_id}").json())


@jobs_app.command("result")
@user_errors
def jobs_result(
    job_id: Annotated[str, typer.Argument(help="Job id.")],
    format: Annotated[str, typer.Option("--format", help="json, csv or gcode.")] = "json",
    item: Annotated[int | None, typer.Option(help="Item index (exports of batches).")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Write here instead of stdout.")]
    = None,
    url: UrlOption = "http://127.0.0.1:8000",
    api_key: KeyOption = None,
) -> None:
    """Fetch a finished job's results (or a CSV/G-code export of one item)."""
    params: dict[str, Any] = {"format": format}
    if item is not None:
        params["item"] = item
    response = _call(url, api_key, "GET", f"/v1/jobs/{job_id}/result", params=params)
    if out is not None:
        out.write_bytes(response.content)
        return
    if format == "json":
        echo_json(response.json())
    else:
        typer.echo(response.text, nl=False)


