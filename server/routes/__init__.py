"""One router module per resource (FastAPI full-stack template style)."""
