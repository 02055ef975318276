"""The methods x labeled-views grid and the paper's Table 1: the library side of ``crossview compare``.

:func:`run_grid` trains the grid's runs (keeping finished ones), :func:`write_outputs` writes the
results table and plot; :func:`label_pool`, :func:`select_cameras` and :func:`subset_rig` choose
the labeled cameras and the cameras the runs train on. Where each run goes, how the nested
labeled sets are drawn and what is written are said once, in the command's help: the docstring
of crossview/commands/compare.py.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

from crossview.formats.rig_folder import RigFolder, write_json_atomic
from crossview.train.spec import ExperimentSpec, SpecError, load_spec, resolve_labeled_cameras

METHODS = ("no_aug", "prior", "cross")
METHOD_NAMES = {"no_aug": "No aug", "prior": "Prior", "cross": "Cross"}


def label_pool(names: list[str], pool: str) -> list[str]:
    if pool == "half":
        return names[::2]
    if pool == "all":
        return list(names)
    chosen = [p.strip() for p in pool.split(",") if p.strip()]
    unknown = [c for c in chosen if c not in names]
    if unknown:
        raise SpecError(f"--label-pool: cameras {unknown} are not in the rig", ["label_pool"])
    return chosen


def select_cameras(names: list[str], text: str) -> list[str]:
    """``--cameras``: a count N (N cameras spread evenly in rig order) or a comma list of names."""
    text = text.strip()
    if text.isdigit():
        count = int(text)
        if not 3 <= count <= len(names):
            raise SpecError(f"--cameras: expected a count in 3..{len(names)} (a triplet needs three), got {count}",
                            ["rig"])
        return [names[(i * len(names)) // count] for i in range(count)]
    chosen = [c.strip() for c in text.split(",") if c.strip()]
    unknown = [c for c in chosen if c not in names]
    if unknown:
        raise SpecError(f"--cameras: cameras {unknown} are not in the rig", ["rig"])
    if len(set(chosen)) != len(chosen) or len(chosen) < 3:
        raise SpecError(f"--cameras: expected at least three distinct cameras, got {chosen}", ["rig"])
    return [c for c in names if c in set(chosen)]


def subset_rig(rig_dir: Path, cameras: list[str], out: Path) -> Path:
    """A rig folder ``out`` holding only ``cameras`` of ``rig_dir``: its own rig.json (same ROI),
    images and masks as links to the original folders. Kept when it already holds exactly that."""
    from crossview.formats.rig_folder import rig_to_dict, staged_folder, write_rig_json
    from crossview.geometry import Rig

    rig = RigFolder.open(rig_dir).rig
    subset = Rig(rig.name, tuple(c for c in rig.cameras if c.name in set(cameras)), rig.roi, rig.classes)
    if (out / "rig.json").exists():
        try:
            if RigFolder.open(out).rig.names == subset.names and \
                    json.loads((out / "rig.json").read_text()) == json.loads(json.dumps(rig_to_dict(subset))):
                return out
        except Exception:  # an unreadable leftover is replaced below
            pass
    with staged_folder(out) as tmp:
        write_rig_json(subset, tmp)
        for kind in ("images", "masks"):
            for cam in subset.cameras:
                source = (Path(rig_dir) / kind / cam.name).resolve()
                if source.is_dir():
                    link = tmp / kind / cam.name
                    link.parent.mkdir(parents=True, exist_ok=True)
                    link.symlink_to(source, target_is_directory=True)
    return out


def read_base_fields(path: str | Path) -> dict:
    """The fields of a ``--spec`` base file, not yet a spec: compare sets ``rig`` and the labels
    itself, so the base need not give them."""
    import yaml

    path = Path(path)
    text = path.read_text()
    suffix = path.suffix.lower()
    if suffix not in (".json", ".yaml", ".yml"):
        raise SpecError(f"--spec {path}: unknown suffix {suffix!r} (use .json, .yaml or .yml)")
    try:
        data = json.loads(text) if suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise SpecError(f"--spec {path}: cannot parse: {exc}") from None
    if not isinstance(data, dict):
        raise SpecError(f"--spec {path}: expected a mapping of spec fields, got {type(data).__name__}")
    return data


def grid_specs(base: ExperimentSpec, rig_names: list[str], methods, counts, pool: list[str]) -> list[ExperimentSpec]:
    specs = []
    for k in counts:
        if k > len(pool):
            raise SpecError(f"--labeled: {k} labeled views requested but the label pool has {len(pool)} cameras",
                            ["labeled_count"])
        draw = base.model_copy(update={"labeled_cameras": None, "labeled_count": k, "label_pool": pool})
        labeled = resolve_labeled_cameras(ExperimentSpec(**draw.model_dump()), rig_names)
        for method in methods:
            specs.append(ExperimentSpec(**{**base.model_dump(), "method": method, "labeled_cameras": labeled,
                                           "labeled_count": None, "label_pool": pool,
                                           "name": f"{method}-L{k}"}))
    return specs


def class_keys(rows: list[dict], prefix: str = "iou/") -> list[str]:
    """The per-class metric keys of the rows (``iou/<class>``, docs/multiclass.md), class order;
    none for a rig of one class."""
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k.startswith(prefix) and k not in keys]
    return keys


def format_table(rows: list[dict], methods, counts) -> str:
    """The paper's Table 1 layout: methods down, (IoU | pixel acc.) x labeled views across.

    A rig of several classes: IoU is the mean over the classes, and a second block gives each
    class's IoU per method (rows ``Cross animal1``, ...)."""
    cell = {(r["method"], r["labeled"]): r for r in rows}
    head = ["Model"] + [f"IoU@{k}" for k in counts] + [f"Acc@{k}" for k in counts]
    lines = [" | ".join(f"{h:>8}" for h in head)]
    lines.append("-" * len(lines[0]))
    for m in methods:
        vals = []
        for key in ("iou", "pixel_acc"):
            for k in counts:
                r = cell.get((m, k))
                vals.append(f"{r[key]:.3f}" if r and r.get(key) is not None else "-")
        lines.append(" | ".join(f"{v:>8}" for v in [METHOD_NAMES.get(m, m)] + vals))
    per_class = class_keys(rows)
    if per_class:
        width = max(len(f"{METHOD_NAMES.get(m, m)} {k[4:]}") for m in methods for k in per_class)
        head = [f"{'Model, class':>{width}}"] + [f"{f'IoU@{k}':>8}" for k in counts]
        lines += ["", " | ".join(head), "-" * len(" | ".join(head))]
        for m in methods:
            for key in per_class:
                vals = []
                for k in counts:
                    r = cell.get((m, k))
                    vals.append(f"{r[key]:.3f}" if r and r.get(key) is not None else "-")
                label = f"{METHOD_NAMES.get(m, m)} {key[4:]}"
                lines.append(" | ".join([f"{label:>{width}}"] + [f"{v:>8}" for v in vals]))
    return "\n".join(lines)


NO_RESULTS_YET = "no finished run yet"


def chart(rows: list[dict], methods, counts, title: str):
    """The comparison's figure (a matplotlib Figure): mean IoU and pixel accuracy against the
    number of labeled views, one curve per method with results. Axes without a curve say so
    (:data:`NO_RESULTS_YET`), and get no legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"no_aug": "tab:blue", "prior": "tab:green", "cross": "tab:red"}
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, key, label in zip(axes, ("iou", "pixel_acc"), ("mean IoU", "pixel accuracy")):
        for m in methods:
            pts = sorted((r["labeled"], r[key]) for r in rows if r["method"] == m and r.get(key) is not None)
            if pts:
                ax.plot(*zip(*pts), marker="o", label=METHOD_NAMES.get(m, m), color=colors.get(m))
        if not ax.lines:
            ax.text(0.5, 0.5, NO_RESULTS_YET, transform=ax.transAxes, ha="center", va="center", color="0.4")
        ax.set_xlabel("labeled views")
        ax.set_ylabel(label)
        ax.set_xticks(list(counts))
        ax.grid(alpha=0.3)
    if axes[0].lines:
        axes[0].legend()
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot(rows: list[dict], methods, counts, path: Path, title: str) -> None:
    """:func:`chart`, written to ``path`` as a PNG."""
    import matplotlib.pyplot as plt

    fig = chart(rows, methods, counts, title)
    try:
        fig.savefig(path, dpi=120)
    finally:
        plt.close(fig)


def run_grid(base: ExperimentSpec, methods, counts, out: Path, *, pool: str = "half", progress: bool = True,
             log=print) -> list[dict]:
    from crossview.train.offline import run_offline

    names = RigFolder.open(base.rig).rig.names
    specs = grid_specs(base, names, methods, counts, label_pool(names, pool))
    rows = []
    for i, spec in enumerate(specs, 1):
        run_dir = out / spec.name
        result_path = run_dir / "result.json"
        if _finished_with(run_dir, spec):
            log(f"[{i}/{len(specs)}] {spec.name}: kept finished run in {run_dir}")
        else:
            if result_path.exists():
                log(f"[{i}/{len(specs)}] {spec.name}: the finished run in {run_dir} had another spec or was "
                    "cancelled; training it again")
            log(f"[{i}/{len(specs)}] {spec.name}: labeled {', '.join(spec.labeled_cameras)}")
            run_offline(spec, run_dir, progress=progress)
        summary = json.loads(result_path.read_text())
        rows.append({"method": spec.method, "labeled": len(spec.labeled_cameras),
                     "labeled_cameras": spec.labeled_cameras, **summary["metrics"],
                     "seconds_per_iteration": summary["seconds_per_iteration"],
                     "transfer_forward_share": summary["transfer_forward_share"], "run": spec.name})
    write_outputs(rows, methods, counts, out, title=Path(base.rig).name)
    return rows


def _finished_with(run_dir: Path, spec: ExperimentSpec) -> bool:
    """A finished, uncancelled run of exactly this spec is in ``run_dir`` (a run of another spec,
    say an earlier lambda_s, must not be reported under this one)."""
    result_path, spec_path = run_dir / "result.json", run_dir / "spec.json"
    if not (result_path.exists() and spec_path.exists()):
        return False
    if json.loads(result_path.read_text()).get("cancelled"):
        return False
    try:
        saved = load_spec(spec_path)  # fields added since it was saved take their defaults
    except (SpecError, ValueError):
        return False
    return saved.model_dump() == spec.model_dump()


def write_outputs(rows, methods, counts, out: Path, title: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "results.json", {"methods": list(methods), "labeled": list(counts), "runs": rows})
    # Several classes: each class's IoU after the mean's columns (none for one class: today's file).
    keys = ["method", "labeled", "iou", "pixel_acc", "iou_full", "pixel_acc_full", "views",
            *class_keys(rows), *class_keys(rows, "iou_full/"),
            "seconds_per_iteration", "transfer_forward_share", "run"]
    with open(out / "results.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    plot(rows, methods, counts, out / "results.png", title)
