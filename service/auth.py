"""Optional API-key authentication of the /v1 routes and ``/metrics``.

With ``CONTOURFEED_API_KEYS`` and ``CONTOURFEED_ADMIN_API_KEYS`` empty (the
default) every request passes. With one or more keys set, every /v1 route
and ``/metrics`` need ``X-API-Key: <key>`` or ``Authorization: Bearer
<key>``; anything else answers 401. Keys are compared in constant time.

Jobs belong to the key that submitted them (:class:`Caller` ``owner``, a
fingerprint of the key, never the key itself): another key neither sees,
reads nor cancels them (404), and the job id is derived from the owner too,
so it does not tell that someone else submitted the same batch. An admin key
sees every job.
"""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer

from service.deps import SettingsDep

__all__ = ["Caller", "CallerDep", "key_owner", "require_api_key"]


@dataclass(frozen=True)
class Caller:
    """Who sent a request: ``owner`` is None when auth is off (one tenant)."""

    owner: str | None = None
    admin: bool = False

    def may_see(self, job_owner: str | None) -> bool:
        """Whether this caller may read or cancel a job of ``job_owner``."""
        return self.owner is None or self.admin or job_owner == self.owner


def key_owner(key: str) -> str:
    """The owner name of an API key: 16 hex digits of its SHA-256 (the key is not stored)."""
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def _matches(offered: str, keys: list[str]) -> bool:
    found = False
    for key in keys:  # every key compared, in constant time each
        found |= hmac.compare_digest(offered.encode(), key.encode())
    return found

_api_key_header = APIKeyHeader(
    name="X-API-Key", auto_error=False, description="API key (when the server has keys set)."
)
_bearer = HTTPBearer(auto_error=False, description="The API key as a bearer token.")


def require_api_key(
    request: Request,
    settings: SettingsDep,
    api_key: Annotated[str | None, Depends(_api_key_header)],
    bearer: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> Caller:
    """The caller; 401 unless auth is off or the request carries a configured key."""
    if not settings.auth_enabled:
        return Caller()
    offered = api_key or (bearer.credentials if bearer is not None else None)
    if offered is not None:
        admin = _matches(offered, settings.admin_api_keys)
        if admin or _matches(offered, settings.api_keys):
            caller = Caller(owner=key_owner(offered), admin=admin)
            request.state.caller = caller
            return caller
    raise HTTPException(
        status_code=status.HTTP_401_UNAUTHORIZED,
        detail="missing or invalid API key (send X-API-Key or Authorization: Bearer)",
        headers={"WWW-Authenticate": "Bearer"},
    )


CallerDep = Annotated[Caller, Depends(require_api_key)]
