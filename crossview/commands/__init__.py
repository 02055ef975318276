"""The ``crossview`` subcommands: one module each, every one with ``add_arguments(parser)`` and
``run(args) -> int``.

A module here imports at its top only the standard library and light modules (names and limits:
crossview.synth.limits, crossview.formats, crossview.check's constants); the work's modules
(torch, numba, cv2, rerun, matplotlib, the geometry, the trainer) are imported inside ``run``.
So building the whole parser, as ``crossview --help`` does, loads none of them
(tests/crossview/commands/test_cli_startup.py, benchmarks/cli/startup.py).
"""
