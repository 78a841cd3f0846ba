"""The FastAPI application: ``create_app()`` wires settings, store, executor, routes.

Run it with ``contourfeed serve`` (uvicorn) or ``uvicorn --factory
service.app:create_app``. The job worker loop runs in the API process unless
``CONTOURFEED_RUN_WORKER=false`` (then run ``python -m service.jobs.worker``
elsewhere against the same database).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import Depends, FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.docs import get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import HTMLResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles

from service import engine
from service.auth import require_api_key
from service.body_size import BodySizeLimitMiddleware
from service.deps import Services
from service.errors import install_error_handlers
from service.jobs.executor import PoolExecutor, make_executor
from service.jobs.store import JobStore
from service.jobs.worker import Worker
from service.metrics import Metrics, MetricsMiddleware
from service.routers import health, jobs, models, optimize, page, predict, preview
from service.settings import Settings, get_settings
from service.slots import SyncSlots

__all__ = ["create_app"]

logger = logging.getLogger(__name__)

_DESCRIPTION = """\
Contour-error-constrained feedrate optimization for CNC machines.

* `POST /v1/optimize`: the fastest feedrate profile of a toolpath whose
  predicted contour error stays within a tolerance (small paths, synchronous).
* `POST /v1/predict`: following and contour errors of your own profile.
* `/v1/jobs`: durable batch jobs (many toolpaths), results and CSV/G-code exports.
* `/v1/models`: the NARX models; upload a trace to train one for your machine.

Errors: 422 carries the file/line/field of a bad toolpath; 413 a body or path
beyond the caps; 503 with `Retry-After` when busy; 401 without a valid API key
(when the server has keys).
"""


#: Where the interactive docs' JavaScript and CSS are served from: Swagger UI 5 (reads
#: OpenAPI 3.1) vendored from the npm package swagger-ui-dist into service/static/swagger
#: (its LICENSE and NOTICE beside it). A shop-floor machine often has no internet, and
#: FastAPI's default pages load Swagger UI and ReDoc from a CDN (a blank page offline).
DOCS_STATIC = "/docs/static"
SWAGGER_DIR = Path(__file__).resolve().parent / "static" / "swagger"


def _install_docs(app: FastAPI) -> None:
    """``GET /docs``: Swagger UI from the package's own files, no network needed."""
    app.mount(DOCS_STATIC, StaticFiles(directory=SWAGGER_DIR), name="docs-static")

    @app.get("/docs", include_in_schema=False)
    def swagger_ui() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title=f"{app.title} - API docs",
            swagger_js_url=f"{DOCS_STATIC}/swagger-ui-bundle.js",
            swagger_css_url=f"{DOCS_STATIC}/swagger-ui.css",
            swagger_favicon_url=f"{DOCS_STATIC}/favicon-32x32.png",
            oauth2_redirect_url="/docs/oauth2-redirect",
            # no badge that sends the document to an online validator
            swagger_ui_parameters={"validatorUrl": None},
        )

    @app.get("/docs/oauth2-redirect", include_in_schema=False)
    def swagger_ui_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the service.

    Parameters
    ----------
    settings : Settings, optional
        Default :func:`service.settings.get_settings` (the environment).
    """
    settings = settings or get_settings()
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    store = JobStore(settings.resolved_database_url)
    executor = make_executor(settings.executor, settings.workers, settings.dask_address,
                             grace_s=settings.solver_grace_s)
    metrics = Metrics(store.counts)
    services = Services(
        settings=settings,
        store=store,
        executor=executor,
        metrics=metrics,
        sync_slots=SyncSlots(settings.max_sync_requests, settings.sync_queue_limit),
        solver=PoolExecutor(settings.max_sync_requests,
                            processes=settings.sync_solver == "processes",
                            grace_s=settings.solver_grace_s),
    )
    if settings.run_worker:
        services.worker = Worker(
            store,
            executor,
            lease_s=settings.lease_s,
            heartbeat_s=settings.heartbeat_s,
            poll_s=settings.poll_s,
            max_running_jobs=settings.max_running_jobs,
            item_options=lambda kind: {"time_limit_s": settings.job_time_limit_s,
                                       "models_dir": str(settings.models_dir.resolve())},
            on_item=metrics.observe_item,
        )

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if services.worker is not None:
            services.worker.start()
        if settings.warm_up:
            threading.Thread(target=engine.warm_up_routes, name="warm-up", daemon=True,
                             args=(settings.default_model, settings.models_dir)).start()
            try:
                services.warm_ups = services.solver.warm_up(settings.default_model,
                                                            settings.models_dir)
            except Exception as err:  # the service runs without it (requests pay the cost)
                logger.warning("solver warm-up not started: %s", err)
        logger.info("contourfeed service up: store %s, executor %s", store.engine.url.drivername,
                    executor.name)
        try:
            yield
        finally:
            if services.worker is not None:
                services.worker.stop()
            executor.shutdown()  # running job items are abandoned: their leases expire
            services.solver.shutdown(wait=True)  # uvicorn has drained the requests by now
            store.close()

    app = FastAPI(
        title="contourfeed",
        version=health._VERSION,
        description=_DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,  # served below from the installed Swagger UI, not from a CDN
        redoc_url=None,
    )
    _install_docs(app)
    app.state.services = services
    app.dependency_overrides[get_settings] = lambda: settings
    install_error_handlers(app)

    secured = [Depends(require_api_key)]
    for router in (optimize.router, predict.router, models.router, jobs.router, preview.router):
        app.include_router(router, dependencies=secured)
    app.include_router(health.router)
    app.include_router(page.router)  # the page at / (its data comes from the secured routes)
    app.state.route_table = [
        (route.path_regex, sorted(route.methods or ()))
        for router in (optimize.router, predict.router, models.router, jobs.router,
                       preview.router, health.router, page.router)
        for route in router.routes
        if isinstance(route, APIRoute)
    ]

    app.add_middleware(
        BodySizeLimitMiddleware,
        max_bytes=settings.max_body_bytes,
        upload_paths={("POST", "/v1/models"): settings.max_upload_bytes},
    )
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST", "DELETE"],
            allow_headers=["Content-Type", "X-API-Key", "Authorization"],
            expose_headers=["Location", "Retry-After"],
        )
    app.add_middleware(MetricsMiddleware, metrics=metrics)
    return app
