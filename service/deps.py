"""Dependencies of the routes, as ``Annotated`` aliases.

:class:`Services` bundles what a running service holds (settings, job store,
executor, worker, the slots of synchronous solves, metrics); ``create_app``
builds it and stores it on ``app.state``. Tests build their own ``Settings``
and pass them to ``create_app`` (which overrides :func:`get_settings`).
"""

from __future__ import annotations

from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import Depends, Request

from service.settings import Settings, get_settings

if TYPE_CHECKING:
    from service.jobs.executor import Executor, PoolExecutor
    from service.jobs.store import JobStore
    from service.jobs.worker import Worker
    from service.metrics import Metrics
    from service.slots import SyncSlots

__all__ = ["Services", "SettingsDep", "ServicesDep", "StoreDep", "get_services", "get_store"]


@dataclass
class Services:
    """Long-lived objects of one app instance."""

    settings: Settings
    store: JobStore
    executor: Executor
    metrics: Metrics
    sync_slots: SyncSlots
    solver: PoolExecutor
    worker: Worker | None = None
    #: Futures of the solver pool's warm-up (:meth:`PoolExecutor.warm_up`), if any.
    warm_ups: list[Future[Any]] = field(default_factory=list)


def get_services(request: Request) -> Services:
    """The :class:`Services` of the app serving ``request``."""
    services: Services = request.app.state.services
    return services


def get_store(services: Annotated[Services, Depends(get_services)]) -> JobStore:
    """The job store."""
    return services.store


SettingsDep = Annotated[Settings, Depends(get_settings)]
ServicesDep = Annotated[Services, Depends(get_services)]
StoreDep = Annotated["JobStore", Depends(get_store)]
