"""Pydantic request and response bodies: the HTTP contract (SPEC section 8)."""
