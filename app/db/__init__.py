"""Persistence: engine, ORM tables and repositories (which never commit)."""
