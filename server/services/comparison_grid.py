"""A comparison's grid: one validated experiment spec per cell (method x labeled cameras) on a
manifest, or the list of everything wrong with the request, each problem naming its field.

The labeled cameras of a count are drawn exactly as ``crossview compare`` draws them locally
(:func:`crossview.compare.label_pool` and :func:`crossview.train.spec.resolve_labeled_cameras`: one
seeded shuffle of the pool, so 2 of 4 labeled views are nested and every method at a count sees
the same labels). Validation needs only the spec module (no torch, no training).
"""
from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from crossview.compare import METHODS
from crossview.compare import label_pool as cli_label_pool
from crossview.train.spec import ExperimentSpec, resolve_labeled_cameras

from crossview.server.core.domain import Cell, Invalid, Manifest

# Fields the comparison sets per cell; a base spec giving them would be silently overridden.
GRID_FIELDS = ("name", "rig", "method", "labeled_cameras", "labeled_count", "label_pool")


def _problem(loc: list, msg: str, kind: str = "value_error") -> dict:
    return {"loc": ["body", *loc], "msg": msg, "type": kind}


def _spec_problems(exc: ValidationError, loc: list) -> list[dict]:
    """A spec's validation errors, one per problem, each located under ``loc`` and naming its field."""
    problems = []
    for item in exc.errors():
        original = (item.get("ctx") or {}).get("error")
        if item["loc"]:
            field = ".".join(str(p) for p in item["loc"])
            problems.append(_problem([*loc, *item["loc"]], f"spec field {field!r}: {item['msg']}", "spec"))
        elif getattr(original, "fields", None):
            problems.append(_problem([*loc, original.fields[0]], str(original), "spec"))
        else:
            problems.append(_problem(loc, f"spec: {item['msg']}", "spec"))
    return problems


def _validate(fields: dict, loc: list, problems: list[dict]) -> ExperimentSpec | None:
    # ExperimentSpec's __init__ turns pydantic's errors into one SpecError whose message joins them,
    # and pydantic calls that __init__ from model_validate too (a custom __init__), so two bad fields
    # would come back as one problem at the first. Validating into a bare instance, as
    # BaseModel.__init__ itself does, gives the raw errors: one per field, each at its own loc.
    spec = ExperimentSpec.__new__(ExperimentSpec)
    try:
        ExperimentSpec.__pydantic_validator__.validate_python(fields, self_instance=spec)
        return spec
    except ValidationError as exc:
        problems.extend(_spec_problems(exc, loc))
        return None


def _pool(manifest: Manifest, pool: str | list[str], problems: list[dict]) -> list[str] | None:
    names = [c.name for c in manifest.cameras]
    if isinstance(pool, str):
        return cli_label_pool(names, pool)
    unknown = [c for c in pool if c not in names]
    if unknown:
        problems.append(_problem(["label_pool"], f"label_pool: cameras {unknown} are not in the rig {names}"))
        return None
    return list(pool)


def _check_against_manifest(spec: ExperimentSpec, manifest: Manifest, loc: list, problems: list[dict]) -> None:
    names = [c.name for c in manifest.cameras]
    unknown = [c for c in spec.labeled_cameras if c not in names]
    if unknown:
        problems.append(_problem([*loc, "labeled_cameras"],
                                 f"labeled_cameras: cameras {unknown} are not in the rig {names}"))
        return
    frames = set(manifest.frames)
    if spec.frames is not None:
        missing = sorted(set(spec.frames) - frames)
        if missing:
            problems.append(_problem(["base_spec", "frames"], f"spec field 'frames': frames {missing} are not in "
                                     f"manifest version {manifest.version} (frames {sorted(frames)})"))
            return
    used = set(spec.frames) if spec.frames is not None else frames
    masked = {m.camera for m in manifest.masks if m.frame in used}
    unmasked = [c for c in spec.labeled_cameras if c not in masked]
    if unmasked:
        problems.append(_problem([*loc, "labeled_cameras"],
                                 f"labeled_cameras: cameras {unmasked} have no mask in the run's frames of "
                                 f"manifest version {manifest.version}"))


def plan_grid(manifest: Manifest, rig_name: str, base_spec: dict[str, Any], *, methods: list[str] | None,
              labeled: list[int] | None, label_pool: str | list[str], cells: list[dict] | None) -> list[Cell]:
    """Every cell's spec, or :class:`Invalid` with the list of problems (nothing is half planned)."""
    problems: list[dict] = []
    for field in GRID_FIELDS:
        if field in base_spec:
            problems.append(_problem(["base_spec", field], f"base_spec.{field}: set by the comparison per cell "
                                     "(methods, labeled, label_pool, cells), not by the base spec"))
    if not manifest.cameras:
        problems.append(_problem(["rig"], f"rig {rig_name!r} has no cameras in manifest version {manifest.version} "
                                 "(upload a calibration first)"))
    elif not manifest.images:
        problems.append(_problem(["rig"], f"rig {rig_name!r} has no frames in manifest version {manifest.version}"))
    if problems:
        raise Invalid(problems)

    rig = str(manifest.rig_id)
    base = {k: v for k, v in base_spec.items() if k not in GRID_FIELDS}
    # The base spec alone (one labeled view as a stand-in), so its errors are named once, not per cell.
    if _validate({**base, "rig": rig, "labeled_count": 1}, ["base_spec"], problems) is None:
        raise Invalid(problems)

    wanted: list[tuple[list, str, list[str]]] = []  # (loc, method, labeled cameras)
    if cells is not None:
        for i, cell in enumerate(cells):
            wanted.append((["cells", i], cell["method"], list(cell["labeled_cameras"])))
    else:
        pool = _pool(manifest, label_pool, problems)
        names = [c.name for c in manifest.cameras]
        for j, k in enumerate(labeled or []):
            if pool is None:
                break
            if k > len(pool):
                problems.append(_problem(["labeled", j], f"labeled: {k} labeled views requested but the label pool "
                                         f"has {len(pool)} cameras"))
                continue
            draw = _validate({**base, "rig": rig, "labeled_count": k, "label_pool": pool}, ["labeled", j], problems)
            if draw is None:
                continue
            chosen = resolve_labeled_cameras(draw, names)
            wanted.extend((["labeled", j], m, chosen) for m in (methods or list(METHODS)))

    planned: list[Cell] = []
    seen: dict[tuple[str, int], list] = {}
    for loc, method, cameras in wanted:
        fields = {**base, "rig": rig, "method": method, "labeled_cameras": cameras, "labeled_count": None,
                  "name": f"{method}-L{len(cameras)}"}
        if label_pool is not None and cells is None:
            fields["label_pool"] = _pool(manifest, label_pool, [])
        spec = _validate(fields, loc, problems)
        if spec is None:
            continue
        _check_against_manifest(spec, manifest, loc, problems)
        key = (method, len(cameras))
        if key in seen:
            problems.append(_problem(loc, f"cells: a second {method} cell with {len(cameras)} labeled views "
                                     f"(the first is {'.'.join(str(p) for p in seen[key])}); Table 1 has one "
                                     "cell per method and count"))
            continue
        seen[key] = loc
        planned.append(Cell(method, list(cameras), spec.model_dump(mode="json")))
    if problems:
        raise Invalid(problems)
    return planned


def cameras_with_new_masks(old: Manifest, new: Manifest) -> list[str]:
    """The cameras (in ``new``'s order) with a mask in ``new`` that ``old`` lacks or holds other bytes of."""
    before = {(m.camera, m.frame): m.sha256 for m in old.masks}
    changed = {m.camera for m in new.masks if before.get((m.camera, m.frame)) != m.sha256}
    return [c.name for c in new.cameras if c.name in changed]


def relaunch_cells(runs, manifest: Manifest, add: list[str]) -> list[dict]:
    """The cells of a comparison launched again: each run's method, its labeled cameras plus
    ``add`` (in ``manifest``'s camera order). Invalid when ``add`` lists a camera twice; plan_grid
    then checks the rest (a camera not in the rig, one without a mask in the run's frames)."""
    if len(set(add)) != len(add):
        raise Invalid([_problem(["add_labeled"], "add_labeled: lists a camera twice")])
    order = {c.name: i for i, c in enumerate(manifest.cameras)}
    cells = []
    for run in runs:
        cameras = sorted(set(run.labeled_cameras) | set(add), key=lambda c: (order.get(c, len(order)), c))
        cells.append({"method": run.method, "labeled_cameras": cameras})
    return cells
