"""Geometry: cameras, rigs, crops, rectification and shape-belief transfer.

Camera, ROI and Rig load without torch (the server validates calibrations with them, and a CLI
command that only refuses a bad name should not pay torch's import); the transfer and the hull
load it when first named.
"""
from crossview.geometry.camera import Camera, crop_homography, crop_image
from crossview.geometry.rig import ROI, Rig

__all__ = ["Camera", "ROI", "Rig", "crop_homography", "crop_image", "shape_transfer", "binary_hull"]


def __getattr__(name: str):
    if name == "shape_transfer":
        from crossview.geometry.transfer import shape_transfer

        return shape_transfer
    if name == "binary_hull":
        from crossview.geometry.hull import binary_hull

        return binary_hull
    raise AttributeError(f"module 'crossview.geometry' has no attribute {name!r}")
