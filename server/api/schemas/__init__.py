"""Request and response bodies, separate Create / Read models: rigs (rigs, frames, masks,
checks), runs (runs, comparisons, results) and worker (the worker protocol)."""
