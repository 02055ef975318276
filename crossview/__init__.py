"""crossview: multiview cross-supervision for semantic segmentation (Yao and Park)."""
from __future__ import annotations

import importlib.abc
import importlib.util
import sys
from pathlib import Path

__version__ = "0.1.0"

# The service, the agent and the migrations are crossview.server, crossview.worker and
# crossview.migrations (docs/architecture.md "Packaging"). Installed, they are folders of this
# package (pyproject.toml's package-dir). In a checkout they are the repository's top-level
# server/, worker/ and migrations/, beside this folder: the finder below maps exactly those three
# names onto the folders of the SAME checkout as this crossview. Without it a git worktree run
# with PYTHONPATH=<worktree> would import crossview from the worktree but crossview.server from
# whichever checkout is editable-installed (setuptools' editable finder answers after the path).
_HERE = Path(__file__).resolve().parent
_CHECKOUT = _HERE.parent
CHECKOUT_FOLDERS = {"crossview.server": "server", "crossview.worker": "worker", "crossview.migrations": "migrations"}


class _CheckoutFolders(importlib.abc.MetaPathFinder):
    """Finds crossview.server / .worker / .migrations in the checkout this crossview lives in."""

    def find_spec(self, name, path=None, target=None):
        folder = CHECKOUT_FOLDERS.get(name)
        if folder is None:
            return None
        init = _CHECKOUT / folder / "__init__.py"
        # Submodules (crossview.server.api, ...) are then found by the ordinary path finder in the
        # package's __path__, which is the checkout's folder.
        return importlib.util.spec_from_file_location(name, init, submodule_search_locations=[str(init.parent)])


def _in_a_checkout() -> bool:
    """A source checkout: pyproject.toml and the folders beside crossview/, none inside it. An
    installed crossview holds its own server/ (and site-packages has no pyproject.toml)."""
    return ((_CHECKOUT / "pyproject.toml").is_file() and not (_HERE / "server").exists()
            and all((_CHECKOUT / folder / "__init__.py").is_file() for folder in CHECKOUT_FOLDERS.values()))


if _in_a_checkout() and not any(isinstance(finder, _CheckoutFolders) for finder in sys.meta_path):
    sys.meta_path.insert(0, _CheckoutFolders())
