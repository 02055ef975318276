"""Shape-belief transfer: the upper bound a set of source views puts on a target view.

For every target pixel ``x`` with ray ``L_x``, the transferred foreground belief is (paper
Eq. maxpool)

    P_t(x) = sup_{X in L_x, X in ROI}  prod_i  P_i(project_i(X)),

the probability of the ray's most likely point of the subject's volume. On binary masks it is
the visual hull seen from the target (Eq. sfs, :func:`crossview.geometry.hull.binary_hull`).

The package, in the order a call runs through it (imports run the same way, top to bottom):

``api``
    :func:`shape_transfer` and :func:`shape_transfer_many`: input checks, then a plan, then the
    search. ``tolerance``: :func:`dilate_maps`, the calibration tolerance applied first.
``direct``, ``rectified``
    the two methods, as ray plans (:class:`RayPlan`: where each ray is sampled; it depends only
    on the cameras and the ROI, so ``plans`` caches it, ``PLAN_CACHE`` and ``PIECE_CACHE``).
    ``direct`` samples each ray inside the ROI at steps of at most ``MAX_STEP_PX`` (half a
    pixel) in every source. ``rectified`` is the paper's Eq. maxpool1: rectify (target, first
    source) so the ray's image in the first source is a row, run the max along the row's
    columns, find the other sources' positions as an exact 1D homography of the column.
``search``
    :func:`~crossview.geometry.transfer.search.search_rays`: each ray's winning sample without
    autograd, then that sample again with autograd. The winners come from ``compiled`` (numba,
    the CPU default) or ``tensor_search`` (the exact pruned search, on CUDA), both equal to
    ``tensor_search.best_samples_exhaustive``, the reference; :func:`search_mode` picks one.
    ``tables``: the conservative tables and bound pyramid the searches read.

Below the package, :mod:`crossview.geometry.sampling` holds what the transfer shares with its
voxel-carving reference (:mod:`crossview.geometry.carving`): rays, projections, reading a map.

Rules shared by both methods (docs/architecture.md):

* A point whose projection falls outside a source's map (``u`` outside ``[-0.5, W - 0.5]``,
  ``v`` outside ``[-0.5, H - 0.5]``) or behind the source camera is *not carved* by that source:
  its factor is 1. No evidence is not evidence of background, so the result stays an upper
  bound on the target's true mask when the subject leaves some source views.
* Rays that miss the ROI (or meet it only behind the target camera) get 0.
* Pixel centers sit at integer coordinates. A map's value at a point is the largest of the
  four pixel centers around it (conservative interpolation, see
  :func:`crossview.geometry.sampling.sample_maps`): with exactly rendered binary masks, bilinear
  sampling leaves points just inside a silhouette's edge below 0.5 and breaks the upper bound.
* ``tolerance_px > 0`` max-pools every source map over a disc of that radius first, so a point
  that projects within ``tolerance_px`` of a foreground pixel keeps its belief: this absorbs
  calibration error (the paper's failure case on handheld social cameras) at the price of a
  looser bound.
* ``robust = k > 0`` leaves out, at every point, the k smallest source factors (the k sources
  that carve it most; :func:`~crossview.geometry.transfer.tables.combine_factors`): on binary
  masks a point is carved only where more than k sources say background, so k bad views are
  tolerated, at the price of a looser hull everywhere (measured in docs/transfer.md). The
  search, its pruning bounds and the gradient through the winner hold as for k = 0.
* The per-view rule (``robust``'s other half, :mod:`.robust`): the views that the calibration
  check flags (``crossview.check.flag_views``) are left out as sources, their maps set to 1
  (:func:`leave_out_sources`), and every other factor is kept; on an exact rig nothing is
  flagged and the transfer is the exact one.

Gradient. The max over a ray is found without autograd; the winning point is then evaluated
again with autograd on, so the backward pass costs one sample per pixel and source, whatever
the number of samples along the ray (the gradient of a max is the gradient at its argmax).
Peak memory of the search is bounded by ``max_memory_bytes`` by chunking the target pixels.

Speed (measured in docs/benchmarks.md). On the CPU the search is a compiled, vectorised loop
(``compiled``). Elsewhere (CUDA) it is tensor code that reads a precomputed conservative table
once per sample instead of four corners, and prunes exactly: a coarse pass gives each ray a
lower bound, a pyramid of max-pooled tables bounds every segment between coarse samples from
above, and only segments that could hold the (first) maximum are sampled finely
(``tensor_search.best_samples_pruned``). :func:`shape_transfer_many` runs several transfers as
one search.
"""
from crossview.geometry.sampling import DEFAULT_MAX_MEMORY_BYTES, MIN_DEPTH, sample_maps
from crossview.geometry.transfer.api import DEFAULT_METHOD, METHODS, shape_transfer, shape_transfer_many
from crossview.geometry.transfer.compiled import EXACT_INDEX_LIMIT
from crossview.geometry.transfer.plans import MAX_STEP_PX, PIECE_CACHE, PLAN_CACHE, PlanCache, RayPlan
from crossview.geometry.transfer.robust import leave_out_sources
from crossview.geometry.transfer.search import SEARCHES, search_mode
from crossview.geometry.transfer.tolerance import dilate_maps

__all__ = ["DEFAULT_MAX_MEMORY_BYTES", "DEFAULT_METHOD", "EXACT_INDEX_LIMIT", "MAX_STEP_PX", "METHODS", "MIN_DEPTH",
           "PIECE_CACHE", "PLAN_CACHE", "PlanCache", "RayPlan", "SEARCHES", "dilate_maps", "leave_out_sources",
           "sample_maps",
           "search_mode", "shape_transfer", "shape_transfer_many"]
