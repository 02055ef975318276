"""The synthetic rigs' kinds and limits, free of numpy and torch: `crossview synth`'s parser reads
them (choices, argument checks) without loading the renderer, so `crossview --help` stays fast."""

RIG_KINDS = ("dome", "ring", "handheld")
MAX_CALIB_NOISE = 45.0  # degrees / percent; beyond that the "calibration" is meaningless
MIN_SIDE, MAX_SIDE = 16, 8192
MIN_ZOOM, MAX_ZOOM = 0.25, 8.0  # focal lengths times the one that fits the ROI (--zoom)
MAX_SUBJECTS = 3  # --subjects: the subject classes a synthetic rig can hold (CLASS_COLORS)
