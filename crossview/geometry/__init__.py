"""Geometry: cameras, rigs, crops, rectification and shape-belief transfer."""
from crossview.geometry.camera import Camera, crop_homography, crop_image
from crossview.geometry.rig import ROI, Rig
from crossview.geometry.transfer import shape_transfer
from crossview.geometry.hull import binary_hull

__all__ = ["Camera", "ROI", "Rig", "crop_homography", "crop_image", "shape_transfer", "binary_hull"]
