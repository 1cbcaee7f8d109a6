"""Use cases: one function per thing a client asks for. They call `models` and the repositories."""
