"""HTTP-level errors of the service and the handlers that turn errors into answers.

Every error answer has the :class:`~service.schemas.ErrorBody` shape. Errors a
user caused (:class:`models.errors.ContourfeedError`, pydantic validation)
answer 4xx with a message naming the file, line and field; nothing a request
carries can produce a 500.
"""

from __future__ import annotations

import logging
import re
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from models.errors import ContourfeedError
from service.engine import ToolpathTooLarge, UnknownModel

__all__ = [
    "ERROR_RESPONSES",
    "ServiceBusy",
    "SolverFailed",
    "SolverTimeLimit",
    "TooLarge",
    "install_error_handlers",
    "outcome_or_raise",
]

logger = logging.getLogger(__name__)


class ServiceBusy(Exception):
    """All slots are taken (503 with Retry-After)."""

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.message = message
        self.retry_after_s = retry_after_s


class SolverFailed(Exception):
    """The solver process crashed or returned no result (500; a server fault)."""


class SolverTimeLimit(Exception):
    """The solver overran its time limit plus the grace period and was stopped (504)."""


class TooLarge(Exception):
    """The request is larger than the server processes this way (413)."""

    def __init__(self, message: str, jobs_url: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.jobs_url = jobs_url


def _server_roots() -> list[str]:
    """Directories of this server that no message may show (longest first)."""
    import tempfile
    from pathlib import Path

    roots = {tempfile.gettempdir(), str(Path.home()), str(Path(__file__).resolve().parents[1])}
    try:
        from service.settings import get_settings

        roots.add(str(get_settings().data_dir.resolve()))
    except Exception:  # noqa: BLE001 - settings that do not load: the other roots still apply
        pass
    return sorted((r for r in roots if len(r) > 1), key=len, reverse=True)


_PATH = re.compile(r"/(?:home|tmp|var|work|usr|opt|srv|root|data|mnt|etc|app|private|Users)"
                   r"(?:/[^\s'\"/:,;()]+)+/?")


def scrub_paths(text: str, roots: list[str] | None = None) -> str:
    """``text`` with every server path replaced by its last component.

    A path under one of the server's directories (data dir, temp dir, home,
    the installation) becomes its file name; so does any other absolute path
    under a usual top-level directory (``/home``, ``/tmp``, ``/var``, ...): a
    message names a file the user sent, never a place on this machine. API
    routes (``/v1/jobs``) are left alone.
    """
    for root in roots if roots is not None else _server_roots():
        text = re.sub(re.escape(root) + r"(?:/[^\s'\"]*)?",
                      lambda m: m.group(0).rstrip("/").rsplit("/", 1)[-1], text)
    return _PATH.sub(lambda m: m.group(0).rstrip("/").rsplit("/", 1)[-1], text)


def _scrub(value: Any) -> Any:
    if isinstance(value, str):
        return scrub_paths(value)
    if isinstance(value, dict):
        return {key: _scrub(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_scrub(item) for item in value]
    return value


def _body(detail: Any, error: dict[str, Any] | None = None, **extra: Any) -> dict[str, Any]:
    body: dict[str, Any] = {"detail": _scrub(detail)}
    if error is not None:
        error = _scrub(error)
    if error is not None:
        body["error"] = error
    body.update({key: value for key, value in extra.items() if value is not None})
    return body


def _clean_validation_errors(errors: Any) -> list[dict[str, Any]]:
    cleaned = []
    for err in errors:
        item = {key: value for key, value in dict(err).items() if key not in ("input", "url")}
        if "ctx" in item:
            item["ctx"] = {key: str(value) for key, value in dict(item["ctx"]).items()}
        cleaned.append(item)
    return list(jsonable_encoder(cleaned))


def _allowed_methods(request: Request) -> set[str]:
    """Methods of every route whose path matches the request's (``app.state.route_table``)."""
    methods: set[str] = set()
    for regex, route_methods in getattr(request.app.state, "route_table", ()):
        if regex.match(request.url.path):
            methods |= set(route_methods)
    return methods


def install_error_handlers(app: FastAPI) -> None:
    """Register the service's exception handlers on ``app``."""

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> Response:
        if exc.status_code == 405:
            # Starlette lists only the first matching route's methods; list every one.
            methods = _allowed_methods(request)
            if methods:
                return JSONResponse(status_code=405, content=_body(str(exc.detail)),
                                    headers={"Allow": ", ".join(sorted(methods))})
        return await http_exception_handler(request, exc)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = _clean_validation_errors(exc.errors())
        too_long = [err for err in errors if err.get("type") == "too_long"]
        if too_long:
            return JSONResponse(status_code=413, content=_body(errors))
        return JSONResponse(status_code=422, content=_body(errors))

    @app.exception_handler(UnknownModel)
    async def _unknown_model(request: Request, exc: UnknownModel) -> JSONResponse:
        return JSONResponse(status_code=404, content=_body(str(exc), exc.to_dict()))

    @app.exception_handler(ToolpathTooLarge)
    async def _toolpath_too_large(request: Request, exc: ToolpathTooLarge) -> JSONResponse:
        return JSONResponse(status_code=413, content=_body(str(exc), exc.to_dict()))

    @app.exception_handler(SolverTimeLimit)
    async def _time_limit(request: Request, exc: SolverTimeLimit) -> JSONResponse:
        return JSONResponse(status_code=504, content=_body(str(exc), status="time_limit"))

    @app.exception_handler(ContourfeedError)
    async def _user_error(request: Request, exc: ContourfeedError) -> JSONResponse:
        return JSONResponse(status_code=422, content=_body(str(exc), exc.to_dict()))

    @app.exception_handler(ServiceBusy)
    async def _busy(request: Request, exc: ServiceBusy) -> JSONResponse:
        return JSONResponse(
            status_code=503,
            content=_body(exc.message),
            headers={"Retry-After": str(exc.retry_after_s)},
        )

    @app.exception_handler(TooLarge)
    async def _too_large(request: Request, exc: TooLarge) -> JSONResponse:
        return JSONResponse(status_code=413, content=_body(exc.message, jobs_url=exc.jobs_url))

    @app.exception_handler(SolverFailed)
    async def _solver_failed(request: Request, exc: SolverFailed) -> JSONResponse:
        logger.error("solver failed on %s: %s", request.url.path, exc)
        return JSONResponse(status_code=500, content=_body(f"solver failure: {exc}"))

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        logger.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse(status_code=500, content=_body("internal server error"))


def _ref(description: str, headers: dict[str, Any] | None = None) -> dict[str, Any]:
    from service.schemas import ErrorBody

    entry: dict[str, Any] = {"model": ErrorBody, "description": description}
    if headers:
        entry["headers"] = headers
    return entry


_RETRY_AFTER = {
    "Retry-After": {"description": "Seconds to wait before retrying.", "schema": {"type": "string"}}
}

#: OpenAPI descriptions of the error answers, by status code.
ERROR_RESPONSES: dict[int, dict[str, Any]] = {
    400: _ref("The body is not decodable (not UTF-8 JSON / multipart)."),
    401: _ref("Missing or wrong API key."),
    404: _ref("No such job or model."),
    409: _ref("The job is not in a state that allows this."),
    413: _ref("Body, toolpath or profile larger than the server accepts."),
    422: _ref("Invalid input: pydantic errors, or the toolpath/trace error with file/line/field."),
    500: _ref("The solver process crashed (a server fault, logged)."),
    504: _ref("The solver overran its time limit plus the grace period and was stopped "
              "(`status`: `time_limit`)."),
    503: _ref("All slots busy or queue full; retry after Retry-After seconds.", _RETRY_AFTER),
}


def responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The ``responses=`` argument of a route for these error codes."""
    return {code: ERROR_RESPONSES[code] for code in codes}


def outcome_or_raise(outcome: dict[str, Any]) -> dict[str, Any]:
    """The result of a :func:`service.jobs.kinds.run_item` outcome, or the matching error.

    User errors come back as their :class:`ContourfeedError` (422, or 404 for an
    unknown model), anything else as :class:`SolverFailed` (500).
    """
    if outcome["status"] == "ok":
        result: dict[str, Any] = outcome["result"]
        return result
    error = dict(outcome.get("error") or {})
    kind = outcome.get("error_kind")
    if kind == "user":
        cls = UnknownModel if str(error.get("message", "")).startswith("no model ") else (
            ContourfeedError)
        raise cls(str(error.get("message", "")), file=error.get("file"), line=error.get("line"),
                  field=error.get("field"))
    if kind == "time_limit":
        raise SolverTimeLimit(str(error.get("message", "time_limit")))
    raise SolverFailed(str(error.get("message", "no result")))
