"""Calibration and data formats.

``FORMATS`` names the calibration formats :func:`crossview.formats.readers.read_calibration`
reads; it lives here, free of numpy and torch, so that `crossview import`'s parser lists them
without loading the readers.
"""

FORMATS = ("rig", "colmap", "nerfstudio", "panoptic", "middlebury", "opencv", "projection")
