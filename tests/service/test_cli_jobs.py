"""``contourfeed jobs``: the service's answers in the command line's words."""

from __future__ import annotations

import httpx
from typer.testing import CliRunner

from service.cli import app, serve_cmd

runner = CliRunner()


def test_jobs_result_names_the_item_option(monkeypatch):
    """The service asks for ``?item=``; on the command line the option is ``--item``."""

    def answer(request: httpx.Request) -> httpx.Response:
        assert request.url.path == "/v1/jobs/abc/result"
        return httpx.Response(409, json={
            "detail": "the job has 2 items: choose one with ?item="})

    monkeypatch.setattr(serve_cmd, "_client", lambda url, api_key: httpx.Client(
        base_url=url, transport=httpx.MockTransport(answer)))
    result = runner.invoke(app, ["jobs", "result", "abc", "--format", "csv"])
    assert result.exit_code == 2
    assert "the job has 2 items: choose one with --item" in result.stderr
    assert "?item=" not in result.stderr
