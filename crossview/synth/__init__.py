"""Synthetic multiview captures: a moving articulated subject in a textured room, seen by a
dome, ring or handheld rig, rendered by exact ray casting (docs/synthetic-data.md).

>>> scene = make_scene(rig="dome", cameras=8, frames=2, size=(160, 120), seed=0)
>>> images, masks = scene.render(0)   # (8, 120, 160, 3) uint8, (8, 120, 160) bool
"""
from crossview.synth.make import SynthScene, make_scene

__all__ = ["SynthScene", "make_scene"]
