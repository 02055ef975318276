"""The HTTP API: the FastAPI app, its dependencies, error mapping, middleware, request and
response schemas and one router module per resource. Imports core, store and services; nothing
below imports it."""
