"""The service with one extra no-op endpoint, for benchmarks only (uvicorn target)."""

from __future__ import annotations

from app.main import create_app

app = create_app()


@app.get("/noop", include_in_schema=False)
async def noop() -> dict[str, str]:
    """The cheapest FastAPI endpoint: what one request costs before any work."""
    return {"status": "ok"}


@app.get("/noop/group-commit", include_in_schema=False)
async def group_commit_stats() -> dict[str, int]:
    """How many quote groups ran and how many quotes they held."""
    commits = app.state.quote_commits
    return {"groups": commits.groups, "units": commits.units}
