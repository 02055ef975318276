"""The service's core: settings and the domain objects and errors every layer speaks
(docs/architecture.md "Layers"). Imports nothing else of server/."""
