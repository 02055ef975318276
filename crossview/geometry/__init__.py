"""Geometry: cameras, rigs, crops, rectification and shape-belief transfer."""
from crossview.geometry.camera import Camera, crop_homography, crop_image
from crossview.geometry.rig import ROI, Rig

__all__ = ["Camera", "ROI", "Rig", "crop_homography", "crop_image"]
