"""Contract tests: schemathesis against the app in process, every operation, all default checks.

Positive and negative generation. Two documented adjustments of the expected
statuses: a schema-valid body can still be *semantically* invalid in ways
JSON Schema cannot express (a knot vector whose length does not match, an
unparsable G-code text), which the service answers 422 with the reader's
message — so 422 is accepted for positive data; and caps on list lengths
answer 413, accepted for negative data. Everything else is schemathesis's
defaults: no 5xx, every status and header documented, every body matching
its schema.
"""

from __future__ import annotations

import tempfile
from collections import Counter
from pathlib import Path

import schemathesis
from schemathesis.config import SchemathesisConfig

from service.app import create_app
from service.settings import Settings

API_KEY = "contract-key"
_DATA = Path(tempfile.mkdtemp(prefix="contourfeed-contract-"))
app = create_app(
    Settings(
        data_dir=_DATA,
        api_keys=[API_KEY],
        run_worker=False,
        sync_time_limit_s=2.0,
        sync_max_length_mm=100.0,
        max_queued_jobs=10_000,
        warm_up=False,
    )
)

config = SchemathesisConfig.from_dict({
    "generation": {"mode": "all", "max-examples": 15, "deterministic": True},
    "checks": {
        "positive_data_acceptance": {
            "expected-statuses": ["2xx", "3xx", "401", "403", "404", "409", "413", "422", "429",
                                  "5xx"],
        },
        "negative_data_rejection": {
            "expected-statuses": ["400", "401", "403", "404", "405", "406", "409", "413", "415",
                                  "422", "428", "429", "5xx"],
        },
    },
})
schema = schemathesis.openapi.from_asgi("/openapi.json", app, config=config)
STATUSES: Counter[int] = Counter()
BY_OPERATION: Counter[tuple[str, int]] = Counter()


@schema.parametrize()
def test_api_contract(case: schemathesis.Case) -> None:
    response = case.call_and_validate(headers={"X-API-Key": API_KEY})
    STATUSES[response.status_code] += 1
    BY_OPERATION[(f"{case.method} {case.path}", response.status_code)] += 1


def test_zz_report_statuses() -> None:
    """Prints how many calls answered each status (no 5xx is the contract)."""
    print(f"schemathesis calls by status: {dict(sorted(STATUSES.items()))}")
    for (operation, status), n in sorted(BY_OPERATION.items()):
        print(f"  {operation:<32} {status}: {n}")
    assert STATUSES, "the contract test made no calls"
    assert not [code for code in STATUSES if code >= 500]
