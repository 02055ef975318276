"""The crossview service: FastAPI app, store and blob storage, in layers whose folders name them
(docs/architecture.md "Layers"): core < store < services < api < cli, imports only downwards.

May import crossview's geometry and formats, never its training loop.
"""
