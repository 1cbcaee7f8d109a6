"""The pricing service: a REST API around `models`, with its persistence."""
