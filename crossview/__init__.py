"""crossview: multiview cross-supervision for semantic segmentation (Yao and Park)."""
__version__ = "0.1.0"
