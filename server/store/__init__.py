"""The store: the database (SQLAlchemy models, migrations), the blobs, and one store module per
resource. Stores return frozen domain objects, never ORM rows; every write is one transaction
(docs/architecture.md "The store's rules"). Imports crossview.server.core only."""
