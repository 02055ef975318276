"""The training loop: labeled supervision, bootstrapped prior and triplet cross-supervision.

Paper Eq. (1): minimize L_L + lambda_s L_S + lambda_p L_P.

The loop knows nothing of HTTP, databases or rerun. It takes a spec and the data and calls the
callbacks in :class:`Callbacks`; the offline command and the worker wire those to files or to
the server.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch

from crossview.geometry import shape_transfer
from crossview.geometry.transfer import dilate_maps, shape_transfer_many
from crossview.geometry.hull import binary_hull
from crossview.losses import cross_view_loss, labeled_loss, prior_loss
from crossview.model import build_model
from crossview.train.data import EvalSet, MultiviewData, color_augment
from crossview.train.evaluate import evaluate, predict_probs
from crossview.train.schedule import lr_at
from crossview.train.spec import ExperimentSpec, resolve_device


@dataclass
class Callbacks:
    """Hooks the loop calls; every one is optional."""

    on_metrics: Callable[[int, dict], None] | None = None         # (iteration, {name: float})
    on_record: Callable[[int, list[dict]], None] | None = None    # (iteration, [view dict])
    on_checkpoint: Callable[[int, dict], None] | None = None      # (iteration, save_checkpoint kwargs)
    on_progress: Callable[[int, int, dict], None] | None = None   # (iteration, total, losses)
    on_bootstrap_progress: Callable[[int, int, dict], None] | None = None  # the prior's no_aug model, as on_progress
    should_stop: Callable[[], bool] | None = None                 # cancellation


@dataclass
class TrainResult:
    model: torch.nn.Module
    iterations_done: int
    losses: list[dict] = field(default_factory=list)  # one dict per iteration
    metrics: dict = field(default_factory=dict)       # final evaluation
    evaluations: list[tuple[int, dict]] = field(default_factory=list)
    seconds_per_iteration: float = 0.0
    # Median seconds per training step (evaluation, recording and checkpoints excluded), and the share
    # of it spent in the transfer's FORWARD pass (its backward runs inside total.backward()).
    transfer_forward_share: float = 0.0
    cancelled: bool = False


def _to_float(images_uint8: torch.Tensor, device) -> torch.Tensor:
    return images_uint8.to(device=device, dtype=torch.float32) / 255.0


def sample_triplets(data: MultiviewData, rng: np.random.Generator, count: int,
                    min_labeled: int = 0) -> list[list[tuple[int, int]]]:
    """``count`` triplets of distinct cameras, each of one random frame.

    ``min_labeled`` views of each triplet are drawn from the frame's labeled cameras (0: labeled
    or not, uniformly, as the paper describes). A labeled view in a triplet gives its unlabeled
    sources the lower bound of the degenerate-case analysis.
    """
    F, C = data.labeled.shape
    frames = [f for f in range(F) if int(data.labeled[f].sum()) >= min_labeled]
    if not frames:
        raise ValueError(f"triplet_min_labeled: no frame has {min_labeled} labeled views")
    out = []
    for _ in range(count):
        f = frames[int(rng.integers(len(frames)))]
        if min_labeled == 0:
            cams = [int(c) for c in rng.choice(C, size=3, replace=False)]
        else:
            labeled = np.flatnonzero(data.labeled[f].numpy())
            first = [int(c) for c in rng.choice(labeled, size=min_labeled, replace=False)]
            rest = [c for c in range(C) if c not in first]
            cams = first + [int(c) for c in rng.choice(rest, size=3 - min_labeled, replace=False)]
        out.append([(f, c) for c in cams])
    return out


def transfer_triplets(data: MultiviewData, spec: ExperimentSpec, triplets, probs: torch.Tensor) -> torch.Tensor:
    """Each view of a triplet is the target of the other two (paper, triplet network).

    probs: (T, 3, S, S) foreground probabilities of the triplets' views, with gradients.
    Returns (T, 3, S, S) transferred upper bounds, differentiable w.r.t. every source. All
    3T transfers run as one search (shape_transfer_many), which pays the per-call cost once.
    """
    jobs = []
    for k, triplet in enumerate(triplets):
        for t in range(3):
            src = [s for s in range(3) if s != t]
            cams = [triplet[s][1] for s in src]
            # The sources' padding beyond their images is no evidence (DESIGN.md): 1 there.
            jobs.append((data.cameras[triplet[t][1]], [data.cameras[s] for s in cams],
                         data.source_evidence(cams, probs[k, src])))
    upper = shape_transfer_many(jobs, data.roi.as_tuple(), method=spec.transfer_method,
                                tolerance_px=spec.tolerance_px)
    return torch.stack(upper).reshape(probs.shape)


def labeled_in_triplets(data: MultiviewData, triplets) -> torch.Tensor:
    """(T, 3) bool: which views of each triplet have a training mask."""
    return torch.tensor([[bool(data.labeled[f, c]) for f, c in t] for t in triplets])


def triplet_bounds(data: MultiviewData, spec: ExperimentSpec, triplets,
                   probs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, float]:
    """The beliefs and upper bounds L_S compares, and the seconds the transfer's forward took.

    probs: (T, 3, S, S) the triplets' predicted foreground probabilities, with gradients.
    ``spec.triplet_labeled_belief``, ``spec.source_push`` and ``spec.unlabeled_bound`` choose
    how labeled views take part, which targets may raise their sources and what bounds an
    unlabeled target (docs/spec.md); the paper's reading is "prediction", "all" and "soft".
    """
    views_f = torch.tensor([f for t in triplets for f, _ in t])
    views_c = torch.tensor([c for t in triplets for _, c in t])
    in_label = labeled_in_triplets(data, triplets).reshape(len(triplets), 3, 1, 1).to(probs.device)
    if spec.triplet_labeled_belief == "mask":
        masks = data.label_masks[views_f, views_c].to(device=probs.device, dtype=probs.dtype)
        probs = torch.where(in_label, masks.reshape(probs.shape), probs)
    started = time.perf_counter()
    upper = transfer_triplets(data, spec, triplets, probs)
    seconds = time.perf_counter() - started
    if spec.unlabeled_bound == "binary":
        # Thresholding commutes with the transfer's max and min, so this is the binary hull of
        # the thresholded sources (Eq. sfs) without a second search.
        upper = torch.where(in_label, upper, (upper.detach() > spec.prior_threshold).to(upper.dtype))
    elif spec.source_push == "labeled":
        # The bound still limits an unlabeled target, but its own (possibly wrong) foreground
        # cannot pull its sources up: that would feed a false positive back into other views.
        upper = torch.where(in_label, upper, upper.detach())
    return probs, upper, seconds


def triplet_cross_loss(data: MultiviewData, spec: ExperimentSpec, triplets,
                       probs: torch.Tensor) -> tuple[torch.Tensor, float]:
    """L_S of a batch of triplets (see triplet_bounds), and the seconds its transfer's forward took."""
    beliefs, upper, seconds = triplet_bounds(data, spec, triplets, probs)
    if spec.unlabeled_target_weight == "uniform":
        return cross_view_loss(beliefs, upper), seconds
    in_label = labeled_in_triplets(data, triplets)
    labeled_sources = in_label.sum(dim=1, keepdim=True) - in_label.long()  # per target, 0-2
    weight = torch.where(in_label, 1.0, labeled_sources / 2.0).to(device=probs.device, dtype=probs.dtype)
    per_view = cross_view_loss(beliefs, upper, reduction="none").mean(dim=(-2, -1))
    return (weight * per_view).mean(), seconds


def compute_priors(data: MultiviewData, spec: ExperimentSpec, device,
                   bootstrap: Callable[[], torch.nn.Module] | None) -> torch.Tensor:
    """Binary-hull prior z_hat (Eq. sfs) for every unlabeled view, (F, C, S, S) bool.

    Frames with >= 2 labeled views: the hull of their labeled masks. Frames with fewer: the hull
    of every other view's thresholded prediction from a model first trained with ``no_aug``
    (paper, "Bootstrapping Prior"; labeled views keep their masks). ``bootstrap`` trains and
    returns that model; it is called only if some frame needs it. ``tolerance_px`` widens the
    hull as it widens L_S's transfer: both absorb the same calibration error.
    """
    F, C = data.labeled.shape
    priors = torch.ones((F, C, data.size, data.size), dtype=torch.bool)
    roi = data.roi.as_tuple()
    needs_bootstrap = [f for f in range(F) if int(data.labeled[f].sum()) < 2]
    predicted = None
    if needs_bootstrap and bootstrap is not None:
        model = bootstrap()
        views = [(f, c) for f in needs_bootstrap for c in range(C)]
        probs = predict_probs(model, data, views, device)
        predicted = {v: (p > spec.prior_threshold) for v, p in zip(views, probs)}
    for f in range(F):
        labeled = [c for c in range(C) if data.labeled[f, c]]
        for c in range(C):
            if data.labeled[f, c]:
                continue
            if len(labeled) >= 2:
                sources = labeled
                maps = data.label_masks[f, sources]
            elif predicted is not None:
                sources = [s for s in range(C) if s != c]
                maps = torch.stack([data.label_masks[f, s] if data.labeled[f, s] else predicted[(f, s)]
                                    for s in sources])
            else:
                continue  # no evidence: the prior stays all-ones (no constraint)
            maps = data.source_evidence(sources, maps)  # padding beyond an image carves nothing
            hull = binary_hull(data.cameras[c], [data.cameras[s] for s in sources], maps.to(torch.float32),
                               roi, threshold=spec.prior_threshold, method=spec.transfer_method,
                               tolerance_px=spec.tolerance_px)
            priors[f, c] = hull.cpu() > 0.5
    if spec.prior_margin_px > 0:
        # Not penalised within the margin of the hull, in the view's own pixels: a smooth network
        # cannot follow a hull that hugs the subject, and L_P right outside it pushes the
        # subject's own edge down too (docs/tuning.md).
        unlabeled = ~data.labeled
        wide = dilate_maps(priors[unlabeled][None].to(torch.float32), spec.prior_margin_px)[0] > 0.5
        priors[unlabeled] = wide
    return priors


def _pick_record_views(data: MultiviewData, eval_set: EvalSet, spec: ExperimentSpec):
    """Fixed unlabeled views to record, with two partner sources each; own RNG, so recording
    never changes the training sample sequence."""
    rng = np.random.default_rng(spec.seed + 7919)
    candidates = list(eval_set.views) or data.unlabeled_views()
    if not candidates:
        return []
    chosen = rng.choice(len(candidates), size=min(spec.record_views, len(candidates)), replace=False)
    out = []
    C = data.labeled.shape[1]
    for i in sorted(int(k) for k in chosen):
        f, c = candidates[i]
        others = [s for s in range(C) if s != c]
        partners = [int(s) for s in rng.choice(others, size=2, replace=False)]
        gt_index = eval_set.views.index((f, c)) if (f, c) in eval_set.views else None
        out.append((f, c, partners, gt_index))
    return out


def _record(model, data, eval_set, spec, device, views, priors) -> list[dict]:
    logs = []
    with torch.no_grad():
        for f, c, partners, gt_index in views:
            batch = _to_float(data.images[f, [c] + partners], device)
            probs = torch.softmax(model(batch), dim=1)[:, 1]
            upper = shape_transfer(data.cameras[c], [data.cameras[s] for s in partners],
                                   data.source_evidence(partners, probs[1:]),
                                   data.roi.as_tuple(), method=spec.transfer_method,
                                   tolerance_px=spec.tolerance_px)
            logs.append({
                "camera": data.camera_names[c], "frame": data.frames[f],
                "image": data.images[f, c].permute(1, 2, 0).numpy(),
                "prediction": probs[0].float().cpu().numpy(),
                "upper_bound": upper.float().cpu().numpy(),
                "prior": priors[f, c].numpy().astype(np.float32) if priors is not None else None,
                "ground_truth": eval_set.crop_masks[gt_index].numpy() if gt_index is not None else None,
            })
    return logs


def train(spec: ExperimentSpec, data: MultiviewData, eval_set: EvalSet, callbacks: Callbacks | None = None,
          *, resume: dict | None = None, _bootstrap_depth: int = 0) -> TrainResult:
    """Train one run. ``resume`` is a loaded checkpoint dict (crossview.train.checkpoint)."""
    cb = callbacks or Callbacks()
    device = resolve_device(spec)
    labeled_views = data.labeled_views()
    if not labeled_views:
        raise ValueError("labeled_cameras: no labeled view has a mask; nothing supervises the model")
    unlabeled_views = data.unlabeled_views()

    # ---- model, optimizer and random streams (all seeded by the spec) ----------------------
    torch.manual_seed(spec.seed)
    model = build_model(spec.model, preset=spec.preset).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=lr_at(spec, 0), weight_decay=spec.weight_decay)
    rng = np.random.default_rng(spec.seed)                       # which views each iteration uses
    aug = torch.Generator().manual_seed(spec.seed + 1)           # color augmentation
    generators = {"sampler": rng, "augment": aug}
    start = 1
    priors = None
    if resume is not None:
        from crossview.train.checkpoint import restore_rng

        model.load_state_dict(resume["model"]["state"])
        optimizer.load_state_dict(resume["optimizer"])
        restore_rng(resume, generators)
        start = int(resume["iteration"]) + 1
        if resume.get("extra", {}).get("priors") is not None:
            priors = resume["extra"]["priors"].to(torch.bool)

    # ---- the bootstrapped prior (prior and cross) ---------------------------------------------
    if spec.method in ("prior", "cross") and priors is None:
        def bootstrap():
            boot_spec = spec.model_copy(update={
                "method": "no_aug", "iterations": spec.bootstrap_iterations_resolved,
                "eval_interval": 10**9, "log_interval": 10**9, "checkpoint_interval": 10**9})
            boot_callbacks = Callbacks(on_progress=cb.on_bootstrap_progress, should_stop=cb.should_stop)
            return train(boot_spec, data, eval_set, boot_callbacks, _bootstrap_depth=_bootstrap_depth + 1).model
        priors = compute_priors(data, spec, device, bootstrap if _bootstrap_depth == 0 else None)
    record_views = _pick_record_views(data, eval_set, spec) if cb.on_record else []

    result = TrainResult(model=model, iterations_done=start - 1)
    transfer_seconds = 0.0
    step_times: list[float] = []  # training steps only: evaluation, recording and checkpoints excluded
    model.train()
    for iteration in range(start, spec.iterations + 1):
        if cb.should_stop is not None and cb.should_stop():
            result.cancelled = True
            break
        step_started = time.perf_counter()
        lr = lr_at(spec, iteration)
        for group in optimizer.param_groups:
            group["lr"] = lr

        # ---- sample this iteration's views -----------------------------------------------------
        sup = [labeled_views[i] for i in rng.integers(len(labeled_views), size=spec.supervised_batch)]
        if spec.method == "cross":
            triplets = sample_triplets(data, rng, spec.triplet_batch, spec.triplet_min_labeled)
            extra = [v for t in triplets for v in t]
        elif spec.method == "prior" and unlabeled_views:
            extra = [unlabeled_views[i] for i in rng.integers(len(unlabeled_views), size=3 * spec.triplet_batch)]
        else:
            extra = []
        views = sup + extra
        idx_f = torch.tensor([v[0] for v in views])
        idx_c = torch.tensor([v[1] for v in views])
        images = _to_float(data.images[idx_f, idx_c], device)
        if spec.color_augment:
            images = color_augment(images.cpu(), aug).to(device)

        # ---- the Siamese branches: one network, one forward pass per branch --------------------
        # The supervised branch and the triplet/prior branch are separate passes through the
        # shared weights, as in the paper's four networks, so each branch's batch norm sees its
        # own batch. One joint batch of labeled and unlabeled views trained measurably worse
        # (docs/benchmarks.md).
        n_sup = len(sup)
        logits = torch.cat([model(images[:n_sup])] + ([model(images[n_sup:])] if extra else []))
        probs = torch.softmax(logits, dim=1)[:, 1]

        # ---- L_L: labeled cross-entropy ------------------------------------------------------------
        labels = data.label_masks[idx_f[:n_sup], idx_c[:n_sup]].to(device).long()
        loss_labeled = labeled_loss(logits[:n_sup], labels, foreground_weight=spec.foreground_weight)
        total = loss_labeled
        terms = {"loss/labeled": float(loss_labeled.detach())}

        # ---- L_P: prior on the unlabeled views among the extra views --------------------------------
        if spec.method in ("prior", "cross") and extra:
            is_unlabeled = ~data.labeled[idx_f[n_sup:], idx_c[n_sup:]]
            if bool(is_unlabeled.any()):
                sel = torch.nonzero(is_unlabeled).squeeze(1)
                z_hat = priors[idx_f[n_sup:][sel], idx_c[n_sup:][sel]].to(device=device, dtype=probs.dtype)
                loss_prior = prior_loss(probs[n_sup:][sel.to(device)], z_hat)
                total = total + spec.lambda_p * loss_prior
                terms["loss/prior"] = float(loss_prior.detach())

        # ---- L_S: triplet cross-view supervision through shape transfer -----------------------------
        if spec.method == "cross":
            p = probs[n_sup:].reshape(len(triplets), 3, *probs.shape[-2:])
            loss_cross, seconds = triplet_cross_loss(data, spec, triplets, p)
            transfer_seconds += seconds
            total = total + spec.lambda_s * loss_cross
            terms["loss/cross"] = float(loss_cross.detach())

        # ---- step ----------------------------------------------------------------------------------
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        optimizer.step()
        step_times.append(time.perf_counter() - step_started)
        terms["loss/total"] = float(total.detach())
        terms["lr"] = lr
        result.losses.append({"iteration": iteration, **terms})
        result.iterations_done = iteration
        if cb.on_metrics:
            cb.on_metrics(iteration, terms)
        if cb.on_progress:
            cb.on_progress(iteration, spec.iterations, terms)

        # ---- evaluate, record, checkpoint ----------------------------------------------------------
        last = iteration == spec.iterations
        if eval_set.views and (iteration % spec.eval_interval == 0 or last) and _bootstrap_depth == 0:
            metrics = evaluate(model, data, eval_set, device)
            result.evaluations.append((iteration, metrics))
            if cb.on_metrics:
                cb.on_metrics(iteration, {f"metric/{k}": v for k, v in metrics["overall"].items()})
            model.train()
        if record_views and (iteration % spec.log_interval == 0 or last or iteration == 1):
            model.eval()
            cb.on_record(iteration, _record(model, data, eval_set, spec, device, record_views, priors))
            model.train()
        if cb.on_checkpoint and (iteration % spec.checkpoint_interval == 0 or last):
            cb.on_checkpoint(iteration, dict(
                model=model, optimizer=optimizer, spec=spec, iteration=iteration,
                metrics=result.evaluations[-1][1]["overall"] if result.evaluations else {},
                extra={"priors": priors, "roi": [data.roi.min.tolist(), data.roi.max.tolist()]},
                generators=generators))

    # The median step, so that one-off warm-up (first allocations, thread pools) does not count.
    result.seconds_per_iteration = float(np.median(step_times)) if step_times else 0.0
    step_total = float(np.sum(step_times))
    result.transfer_forward_share = transfer_seconds / step_total if step_total > 0 else 0.0
    if result.evaluations:
        result.metrics = result.evaluations[-1][1]
    return result
