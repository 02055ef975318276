"""Stores: every write is one transaction; they return server.domain objects, never ORM rows."""
