"""One router module per resource (the FastAPI full-stack template's api/routes)."""
