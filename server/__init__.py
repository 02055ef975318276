"""The crossview service: FastAPI app, store and blob storage (DESIGN.md "The pieces").

May import crossview's geometry and formats, never its training loop.
"""
