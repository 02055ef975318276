"""Which pixels of a decoded two-valued mask image are the subject: one rule for every reader
(the library's import, the server's upload, the export's round trip)."""
from __future__ import annotations

import numpy as np


def subject_pixels(image: np.ndarray) -> np.ndarray:
    """bool (H, W) of an image as OpenCV decodes it (gray, BGR or BGRA): nonzero in gray or in
    any colour channel is subject, except where an alpha channel is 0. An editor's RGBA export is
    read as it looks: opaque black is background, and so is every fully transparent pixel of a
    cut-out whatever colour it holds (read as "any channel nonzero", alpha alone made every
    pixel subject)."""
    if image.ndim == 2:
        return image > 0
    subject = (image[..., :3] > 0).any(axis=2)
    if image.shape[2] == 4:
        subject &= image[..., 3] > 0
    return subject
