"""Real multiview data sets, loaded as crossview rigs with images and masks."""
from crossview.datasets.middlebury import (MiddleburyRing, load_ring, resize_view, silhouette_mask,
                                           write_rig_folder)

__all__ = ["MiddleburyRing", "load_ring", "resize_view", "silhouette_mask", "write_rig_folder"]
