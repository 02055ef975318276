"""How the cross-view term L_S is formed: :class:`CrossSupervision` and its named presets."""
from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from crossview.train.spec.errors import SpecError


class CrossSupervision(BaseModel):
    """How the cross-view term L_S is formed (paper Eq. for L_S; docs/spec.md, docs/tuning.md).

    Three choices, each a closed set, so that no combination is invalid:

    - ``labeled_per_triplet``: how many views of each triplet are drawn from the frame's labeled
      cameras, 0-3 (paper: 0, any views). A labeled view gives its unlabeled partners the lower
      bound of the paper's degenerate-case analysis.
    - ``labeled_belief``: how a labeled view of a triplet enters L_S: ``"prediction"`` (paper:
      the network's belief, as any view's) or ``"mask"`` (its label: as a source it transfers the
      exact bound, as a target it raises its sources only where the subject truly is).
    - ``unlabeled_bound``: the bound an unlabeled target is compared with, and whether that
      target may raise its sources through it (labeled targets always do):
      ``"soft_raises_sources"`` (paper: the transferred beliefs, gradients reach the sources),
      ``"soft"`` (the transferred beliefs, held fixed: the target's own, possibly wrong,
      foreground cannot pull its sources up) or ``"binary"`` (the hull of its sources
      thresholded at ``prior_threshold``, Eq. sfs, as the prior; a constant).

    And one saving: ``forward_labeled`` (default True), whether a triplet's labeled views go
    through the network's second branch. With ``labeled_belief "mask"`` their prediction is
    never read there (L_S takes the mask, L_P skips labeled views, L_L is the other branch's),
    so False skips them: the same losses but for batch norm's statistics, which then see only
    the unlabeled views (issue 24's candidate S1, docs/regimes.md).

    Named presets: ``"tuned"`` (the defaults, chosen on the tuning rigs) and ``"paper"`` (the
    paper's reading). A spec field of this type accepts a preset's name.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    labeled_per_triplet: int = Field(1, ge=0, le=3)
    labeled_belief: Literal["prediction", "mask"] = "mask"
    # soft_raises_sources since 2026-12-19 ("soft" before): chosen on issue 11's tuning rigs, where
    # a held-fixed bound let L_S carve the subject away through the network's own beliefs
    # (docs/regime-results.md, "Candidate 2").
    unlabeled_bound: Literal["soft_raises_sources", "soft", "binary"] = "soft_raises_sources"
    forward_labeled: bool = True

    @model_validator(mode="after")
    def _skipping_needs_masks(self) -> "CrossSupervision":
        if not self.forward_labeled:
            if self.labeled_belief != "mask":
                raise ValueError("forward_labeled false needs labeled_belief 'mask': with 'prediction' a "
                                 "labeled view's prediction is its belief in L_S, so the network must see it")
            if self.labeled_per_triplet == 3:
                raise ValueError("forward_labeled false with labeled_per_triplet 3: every view of a triplet "
                                 "is labeled, so nothing would go through the branch and L_S would train nothing")
        return self

    @classmethod
    def named(cls, preset: str) -> "CrossSupervision":
        """The preset ``"tuned"`` or ``"paper"``."""
        if preset not in CROSS_SUPERVISION_PRESETS:
            raise SpecError(f"cross_supervision: unknown preset {preset!r} (presets: "
                            f"{', '.join(CROSS_SUPERVISION_PRESETS)})", ["cross_supervision"])
        return cls(**CROSS_SUPERVISION_PRESETS[preset])

    @property
    def preset_name(self) -> str | None:
        """The name of the preset these choices are, or None."""
        return next((name for name, fields in CROSS_SUPERVISION_PRESETS.items() if self == CrossSupervision(**fields)),
                    None)


CROSS_SUPERVISION_PRESETS: dict[str, dict[str, Any]] = {
    "tuned": {},  # the defaults (docs/tuning.md, "How labeled views and gradients enter L_S")
    "paper": {"labeled_per_triplet": 0, "labeled_belief": "prediction", "unlabeled_bound": "soft_raises_sources"},
}
