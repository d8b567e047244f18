"""The API reference at `/docs`: one self-contained page from the OpenAPI document (Swagger UI and ReDoc would load
their scripts from a CDN)."""

from __future__ import annotations

import html
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse

router = APIRouter()


def docs_page(openapi: dict[str, Any]) -> str:
    """The API reference as one self-contained page (Swagger UI and ReDoc would load their scripts from a CDN)."""
    rows = []
    for path, item in openapi["paths"].items():
        for method, op in item.items():
            codes = ", ".join(op.get("responses", {}))
            doc = html.escape(op.get("description") or op.get("summary", ""))
            rows.append(
                f"<tr><td><code>{method.upper()} {html.escape(path)}</code></td><td>{doc}</td><td>{codes}</td></tr>"
            )
    return (
        f"<!doctype html><meta charset=utf-8><title>{openapi['info']['title']} API</title>"
        f"<h1>{openapi['info']['title']} API</h1><p>{html.escape(openapi['info'].get('description', ''))} "
        "The schema of every body: <a href=openapi.json>openapi.json</a>.</p>"
        f"<table border=1 cellpadding=4><tr><th>route</th><th>what</th><th>status codes</th></tr>{''.join(rows)}"
        "</table>"
    )


@router.get("/docs", include_in_schema=False)
def docs(request: Request) -> HTMLResponse:
    return HTMLResponse(docs_page(request.app.openapi()))
