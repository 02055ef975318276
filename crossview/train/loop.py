"""The training loop: labeled supervision, the prior and triplet cross-supervision.

Paper Eq. (1): minimize L_L + lambda_s L_S + lambda_p L_P.

A run is two steps: :func:`prepare_priors` (the prior z_hat of ``prior`` and ``cross`` runs,
which may first train the bootstrap model), then :func:`train`, one loop from top to bottom.
The method's parts (which views a step uses, L_P and L_S) are in crossview.train.method, the
prior's hulls in crossview.train.prior.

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
from crossview.geometry.class_bounds import subject_probability
from crossview.losses import labeled_loss
from crossview.precision import grad_scaler, network_autocast
from crossview.train.data import EvalSet, MultiviewData, color_augment
from crossview.train.evaluate import evaluate
from crossview.train.method import (Transfer, branch_forwarded, branch_logits, prior_term, sample_branch_views,
                                    triplet_cross_loss, uses_prior)
from crossview.train.prior import bootstrap_spec, frames_to_bootstrap, hull_priors, thresholded_predictions
from crossview.train.schedule import lr_at
from crossview.train.spec import ExperimentSpec, resolve_device
from crossview.train.warm_start import build_initial_model

# Imported from here by benchmarks (train_step.py, prior_init.py, prior_diagnosis.py), from
# before the method left the loop.
from crossview.train.method import sample_triplets  # noqa: E402,F401
from crossview.train.prior import compute_priors  # noqa: E402,F401


@dataclass
class Callbacks:
    """Hooks the loop calls; every one is optional."""

    on_metrics: Callable[[int, dict], None] | None = None         # (iteration, {name: float})
    on_record: Callable[[int, list[dict]], None] | None = None    # (iteration, [view dict])
    on_checkpoint: Callable[[int, dict], None] | None = None      # (iteration, save_checkpoint kwargs)
    on_progress: Callable[[int, int, dict], None] | None = None   # (iteration, total, losses)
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


def prepare_priors(spec: ExperimentSpec, data: MultiviewData, *, resume: dict | None = None,
                   progress: Callable[[int, int, dict], None] | None = None,
                   should_stop: Callable[[], bool] | None = None) -> torch.Tensor | None:
    """The prior z_hat (F, C, S, S) bool that a ``prior`` or ``cross`` run trains against; None
    for ``no_aug``. Run it before :func:`train` and pass the result as ``priors``.

    Resuming, the checkpoint's priors. Otherwise the binary hulls (crossview.train.prior), for
    which frames with fewer than two labeled views first need the bootstrap model: a ``no_aug``
    run of ``bootstrap_iterations`` on the same data (paper, "Bootstrapping Prior"), trained here
    with no evaluation, recording or checkpoint of its own. ``progress`` and ``should_stop`` are
    the bootstrap's :class:`Callbacks` ``on_progress`` and ``should_stop`` (``crossview train``
    shows that progress as a bar of its own).
    """
    if not uses_prior(spec.method):
        return None
    stored = (resume or {}).get("extra", {}).get("priors")
    if stored is not None:
        return stored.to(torch.bool)
    predicted = None
    frames = frames_to_bootstrap(data.labeled)
    if frames:
        bootstrap = train(bootstrap_spec(spec), data, EvalSet.empty(data.size),
                          Callbacks(on_progress=progress, should_stop=should_stop)).model
        predicted = thresholded_predictions(bootstrap, data, frames, resolve_device(spec), spec.prior_threshold)
    return hull_priors(data, predicted, threshold=spec.prior_threshold, transfer=Transfer.of(spec, data),
                       margin_px=spec.prior_margin_px, robust_rule=spec.prior_robust)


def _pick_record_views(data: MultiviewData, eval_set: EvalSet, seed: int, count: int):
    """Fixed unlabeled views to record, with two partner sources each; own RNG, so recording
    never changes the training sample sequence."""
    rng = np.random.default_rng(seed + 7919)
    candidates = list(eval_set.views) or data.unlabeled_views()
    if not candidates:
        return []
    chosen = rng.choice(len(candidates), size=min(count, len(candidates)), replace=False)
    out = []
    C = data.labeled.shape[1]
    for i in sorted(int(k) for k in chosen):
        f, c = candidates[i]
        others = [s for s in range(C) if s != c]
        partners = [int(s) for s in rng.choice(others, size=2, replace=False)]
        gt_index = eval_set.views.index((f, c)) if (f, c) in eval_set.views else None
        out.append((f, c, partners, gt_index))
    return out


def _record(model, data, eval_set, transfer: Transfer, device, views, priors) -> list[dict]:
    logs = []
    with torch.no_grad():
        for f, c, partners, gt_index in views:
            batch = _to_float(data.images[f, [c] + partners], device)
            probs = subject_probability(torch.softmax(model(batch), dim=1))
            upper = shape_transfer(data.cameras[c], [data.cameras[s] for s in partners],
                                   transfer.evidence(data, partners, probs[1:]),
                                   data.roi.as_tuple(), method=transfer.method,
                                   tolerance_px=transfer.tolerance_px, robust=transfer.robust)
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
          *, resume: dict | None = None, priors: torch.Tensor | None = None) -> TrainResult:
    """Train one run. ``resume`` is a loaded checkpoint dict (crossview.train.checkpoint);
    ``priors`` the z_hat of prepare_priors, required by ``prior`` and ``cross``."""
    cb = callbacks or Callbacks()
    device = resolve_device(spec)
    labeled_views = data.labeled_views()
    if not labeled_views:
        raise ValueError("labeled_cameras: no labeled view has a mask; nothing supervises the model")
    if uses_prior(spec.method) and priors is None:
        raise ValueError(f"method {spec.method!r} trains against the prior z_hat: pass "
                         "priors=prepare_priors(spec, data, resume=resume) (crossview.train.loop)")
    choice, transfer = spec.cross_supervision, Transfer.of(spec, data)

    # ---- model, optimizer and random streams (all seeded by the spec) ----------------------
    torch.manual_seed(spec.seed)
    # From scratch, or from the spec's init / backbone_weights (crossview/train/warm_start.py);
    # K+1 outputs for a rig of K >= 2 classes, one class builds exactly today's network.
    model = build_initial_model(spec, resuming=resume is not None, classes=data.classes).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=lr_at(spec, 0), weight_decay=spec.weight_decay)
    scaler = grad_scaler(device, spec.autocast)  # float16 autocast on CUDA only; else a no-op
    rng = np.random.default_rng(spec.seed)                       # which views each iteration uses
    aug = torch.Generator().manual_seed(spec.seed + 1)           # color augmentation
    generators = {"sampler": rng, "augment": aug}
    start = 1

    # ---- resume: weights, optimizer state, random streams and the step from a checkpoint -----
    if resume is not None:
        from crossview.train.checkpoint import restore_rng

        model.load_state_dict(resume["model"]["state"])
        optimizer.load_state_dict(resume["optimizer"])
        restore_rng(resume, generators)
        start = int(resume["iteration"]) + 1
    record_views = _pick_record_views(data, eval_set, spec.seed, spec.record_views) if cb.on_record else []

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

        # ---- sample this iteration's views: labeled ones for L_L, the method's for its branch ---
        sup = [labeled_views[i] for i in rng.integers(len(labeled_views), size=spec.supervised_batch)]
        extra, triplets = sample_branch_views(spec.method, data, rng, triplet_batch=spec.triplet_batch,
                                              labeled_per_triplet=choice.labeled_per_triplet)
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
        with network_autocast(device, spec.autocast):  # the network only (crossview/precision.py)
            # A triplet's labeled views skip the branch when nothing reads their prediction
            # (cross_supervision.forward_labeled false); otherwise every view goes, as before.
            supervised = model(images[:n_sup])
            logits = torch.cat([supervised] + (
                [branch_logits(model, images[n_sup:], branch_forwarded(data, extra, triplets, choice),
                               like=supervised.detach())]
                if extra else []))
        logits = logits.float()  # the transfer, the bounds and the losses run in float32
        # The subject probability (one class: the foreground channel itself). It is what L_S and
        # L_P bound for every class: behind any subject another may hide, so the transfer and the
        # hull of class k are the union's, and the classes' terms sum to this map's
        # (crossview.geometry.class_bounds, docs/multiclass.md).
        probs = subject_probability(torch.softmax(logits, dim=1))

        # ---- L_L: labeled cross-entropy (over K+1 classes for a class rig) --------------------------
        labels = data.label_targets(idx_f[:n_sup], idx_c[:n_sup]).to(device)
        # Ignored pixels (docs/training.md) count nowhere; None (no view has any) is today's mean.
        counted = data.label_counted(idx_f[:n_sup], idx_c[:n_sup])
        loss_labeled = labeled_loss(logits[:n_sup], labels, None if counted is None else counted.to(device),
                                    foreground_weight=spec.foreground_weight)
        total = loss_labeled
        terms = {"loss/labeled": float(loss_labeled.detach())}

        # ---- L_P: the prior on the unlabeled views of the branch (prior, cross) ---------------------
        loss_prior = prior_term(probs[n_sup:], extra, data.labeled, priors) if priors is not None and extra else None
        if loss_prior is not None:
            total = total + spec.lambda_p * loss_prior
            terms["loss/prior"] = float(loss_prior.detach())

        # ---- L_S: triplet cross-view supervision through shape transfer (cross) ---------------------
        if triplets is not None:
            p = probs[n_sup:].reshape(len(triplets), 3, *probs.shape[-2:])
            loss_cross, seconds = triplet_cross_loss(data, triplets, p, choice, threshold=spec.prior_threshold,
                                                     transfer=transfer)
            transfer_seconds += seconds
            total = total + spec.lambda_s * loss_cross
            terms["loss/cross"] = float(loss_cross.detach())

        # ---- step ----------------------------------------------------------------------------------
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(total).backward()
        scaler.step(optimizer)
        scaler.update()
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
        if eval_set.views and (iteration % spec.eval_interval == 0 or last):
            metrics = evaluate(model, data, eval_set, device)
            result.evaluations.append((iteration, metrics))
            if cb.on_metrics:
                cb.on_metrics(iteration, {f"metric/{k}": v for k, v in metrics["overall"].items()})
            model.train()
        if record_views and (iteration % spec.log_interval == 0 or last or iteration == 1):
            model.eval()
            cb.on_record(iteration, _record(model, data, eval_set, transfer, device, record_views, priors))
            model.train()
        if cb.on_checkpoint and (iteration % spec.checkpoint_interval == 0 or last):
            cb.on_checkpoint(iteration, dict(
                model=model, optimizer=optimizer, spec=spec, iteration=iteration,
                metrics=result.evaluations[-1][1]["overall"] if result.evaluations else {},
                extra={"priors": priors, "roi": [data.roi.min.tolist(), data.roi.max.tolist()],
                       **({"classes": list(data.classes)} if data.classes else {})},
                generators=generators))

    # The median step, so that one-off warm-up (first allocations, thread pools) does not count.
    result.seconds_per_iteration = float(np.median(step_times)) if step_times else 0.0
    step_total = float(np.sum(step_times))
    result.transfer_forward_share = transfer_seconds / step_total if step_total > 0 else 0.0
    if result.evaluations:
        result.metrics = result.evaluations[-1][1]
    return result
