"""Synthetic multiview captures: a moving articulated subject in a textured room, seen by a
dome, ring or handheld rig, rendered by exact ray casting (docs/synthetic-data.md).

>>> scene = make_scene(rig="dome", cameras=8, frames=2, size=(160, 120), seed=0)
>>> images, masks = scene.render(0)   # (8, 120, 160, 3) uint8, (8, 120, 160) bool
"""
from __future__ import annotations

__all__ = ["SynthScene", "make_scene"]


def __getattr__(name: str):
    # Loaded on first use (PEP 562): `crossview synth`'s parser imports crossview.synth.limits,
    # which must not pull in the renderer and torch through this package file.
    if name in __all__:
        from crossview.synth import make

        return getattr(make, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
