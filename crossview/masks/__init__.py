"""Masks as labeling tools export them, and back (issue 22; docs/labeling.md).

One module for every mask format crossview reads or writes, used by ``crossview import`` and the
server alike. A reader turns an export into :class:`~crossview.masks.types.LabeledImage` records
(shapes not decoded yet, so a server can match images to cameras before allocating anything); a
renderer decodes one image at a time into a :class:`~crossview.masks.types.ViewMask`.
"""
