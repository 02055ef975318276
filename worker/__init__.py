"""The crossview worker: claims runs from a crossview server over HTTP, fetches their data,
trains them with the library's loop and sends back metrics, recordings, checkpoints and
results (docs/architecture.md, "The pieces"). It imports crossview and httpx, never the server."""
