"""Process entry points: `crossview serve` (uvicorn, local workers, the live proxy) and
`crossview token`. The top layer: may import every other layer of server/, nothing imports it
but crossview's command line."""
