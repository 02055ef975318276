"""Domain services: what a request does beyond one store call (ingesting uploads, running checks,
planning comparison grids, assembling recordings, sweeping leases and blobs), and the container
that holds the store and settings for one app. Imports crossview.server.core and crossview.server.store only."""
