"""Pydantic request and response bodies: the HTTP contract (docs/service.md; every field is in
the OpenAPI document)."""
