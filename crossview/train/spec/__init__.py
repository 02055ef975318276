"""The experiment spec: every hyperparameter of one run (docs/spec.md).

The public names are importable from here; each lives in a small module of its own:

- ``model``: :class:`ExperimentSpec`, the one place its defaults are typed, :func:`spec_from_dict`
  and :func:`spec_json_schema` (what ``GET /api/spec/schema`` serves).
- ``cross_supervision``: :class:`CrossSupervision`, how L_S is formed, and its presets.
- ``errors``: :class:`SpecError`, naming the offending field(s).
- ``migration``: specs written before ``cross_supervision``, loaded with their old meaning.
- ``files``: :func:`load_spec` and :func:`save_spec` (JSON or YAML).
- ``labels``: :func:`resolve_labeled_cameras`, the seeded draw of a run's labeled cameras.
- ``device``: :func:`resolve_device` (imports torch when called, not before).
- ``init``: the fields ``init`` and ``backbone_weights`` parsed (:func:`parse_init`), and
  ``TORCHVISION_MODELS``.
"""
from crossview.train.spec.cross_supervision import CROSS_SUPERVISION_PRESETS, CrossSupervision
from crossview.train.spec.device import resolve_device
from crossview.train.spec.errors import SpecError
from crossview.train.spec.files import load_spec, save_spec
from crossview.train.spec.init import TORCHVISION_MODELS, InitSource, parse_init
from crossview.train.spec.labels import resolve_labeled_cameras
from crossview.train.spec.migration import OLD_CROSS_FIELDS
from crossview.train.spec.model import DEVICE_PATTERN, ExperimentSpec, spec_from_dict, spec_json_schema

__all__ = ["CROSS_SUPERVISION_PRESETS", "CrossSupervision", "DEVICE_PATTERN", "ExperimentSpec", "InitSource",
           "OLD_CROSS_FIELDS", "SpecError", "TORCHVISION_MODELS", "load_spec", "parse_init", "resolve_device",
           "resolve_labeled_cameras", "save_spec", "spec_from_dict", "spec_json_schema"]
