"""The REST schema states the optimizer's toolpath bounds, and every toolpath form is refused
alike (422, one message) when it breaks them."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient

from optimizer.toolpath.formats import bounds
from service import schemas
from service.app import create_app
from service.settings import Settings


def test_schema_bounds_are_the_readers_bounds():
    assert schemas.MAX_DEGREE == bounds.MAX_DEGREE
    assert schemas.MAX_COORDINATE_MM == bounds.MAX_COORDINATE_MM
    assert schemas.MAX_WEIGHT == bounds.MAX_WEIGHT_RATIO
    degree = schemas.NurbsSegment.model_json_schema()["properties"]["degree"]
    assert degree["maximum"] == bounds.MAX_DEGREE


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(settings.model_copy(update={"run_worker": False}))) as client:
        yield client


def _optimize(client: TestClient, toolpath: Any) -> Any:
    return client.post("/v1/optimize", json={"toolpath": toolpath, "tolerance_mm": 0.05})


def test_huge_weight_in_gcode_text_is_422_at_once(client: TestClient) -> None:
    # used to lock up the service's main process (unbounded arc-length refinement)
    text = "G21 G17 G90\nF1000\nG0 X0 Y0\nG5.2 X10 Y5 P1\nX20 Y5 P1000000000000\nX30 Y0 P1\nG5.3\n"
    response = _optimize(client, {"format": "gcode", "text": text, "name": "gw.ngc"})
    assert response.status_code == 422
    error = response.json()["error"]
    assert (error["file"], error["line"], error["field"]) == ("gw.ngc", 5, "P")


def test_weight_spread_in_the_object_form_is_422(client: TestClient) -> None:
    # each weight within the schema's (0, 1e6], their ratio 1e12 is not
    segment = {"degree": 2, "control_points": [[0, 0], [10, 5], [20, 0]],
               "weights": [1e-6, 1e6, 1e-6]}
    response = _optimize(client, {"segments": [segment]})
    assert response.status_code == 422
    assert response.json()["error"]["field"] == "segments[0].weights[1]"


@pytest.mark.parametrize("toolpath", [
    {"segments": [{"degree": 3, "control_points": [[5, 5], [5, 5], [5, 5], [5, 5]]}]},
    {"format": "json", "text": '{"degree": 1, "control_points": [[0, 0], [1e-12, 0]]}'},
    {"format": "gcode", "text": "G21\nF100\nG0 X5 Y5\nG5.2 X5 Y5 P1\nX5 Y5 P1\nG5.3\n"},
])
def test_zero_length_segment_is_one_message_in_every_form(client: TestClient,
                                                          toolpath: Any) -> None:
    response = _optimize(client, toolpath)
    assert response.status_code == 422
    assert "cutting segment 1 has zero length" in response.json()["error"]["message"]


def test_degree_above_the_maximum_is_422_in_text_form(client: TestClient) -> None:
    text = '{"degree": 21, "control_points": %s}' % [[i, i % 2] for i in range(22)]
    response = _optimize(client, {"format": "json", "text": text})
    assert response.status_code == 422 and response.json()["error"]["field"] == "degree"
