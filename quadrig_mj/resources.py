"""The files quadrig ships with, found as package data through :mod:`importlib.resources`.

The source tree keeps them in top-level folders (``models/``, ``scenarios/``,
``controllers/gains/*.toml``, ``docs/paper_reference.toml``); ``pyproject.toml`` maps each
folder to a package (``quadrig_models``, ``quadrig_scenarios``, ``quadrig_controllers``,
``quadrig_docs``), so the same lookup works from a checkout, an editable install and a
wheel installed anywhere. Nothing here writes: outputs go to the current directory or where
the user says (``quadrig compare --docs`` is the one way to write into a checkout's
``docs/``; :func:`checkout_docs_dir`).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from quadrig_mj.errors import QuadrigError

#: Package that holds ``rig.xml`` and ``scene.xml`` (source folder ``models/``).
MODELS = "quadrig_models"
#: Package that holds the built-in ``*.toml`` scenarios (source folder ``scenarios/``).
SCENARIOS = "quadrig_scenarios"
#: Package that holds the gain sets ``gains/*.toml`` (source folder ``controllers/``).
CONTROLLERS = "quadrig_controllers"
#: Package that holds ``paper_reference.toml`` (source folder ``docs/``).
DOCS = "quadrig_docs"


def resource_path(package: str, name: str) -> Path:
    """The file ``name`` of ``package`` as a real filesystem path.

    MuJoCo opens models by path (and ``scene.xml`` includes ``rig.xml`` next to it), so the
    package must be installed as files (the normal case for a wheel or a checkout), not
    inside a zip archive.
    """
    t = resources.files(package).joinpath(name)
    if not isinstance(t, Path):  # e.g. a zipimport reader
        raise QuadrigError(f"{package}/{name} is not a file on disk ({t!r}); install quadrig "
                           "unzipped (pip install)")
    return t


def package_dir(package: str) -> Path:
    """The directory of ``package`` (see :func:`resource_path`)."""
    t = resources.files(package)
    if not isinstance(t, Path):
        raise QuadrigError(f"package {package} is not a directory on disk ({t!r})")
    return t


def _is_checkout(root: Path) -> bool:
    return ((root / "pyproject.toml").is_file() and (root / "models" / "rig.xml").is_file()
            and (root / "docs" / "paper_reference.toml").is_file())


def checkout_docs_dir(cwd: Path | None = None) -> Path:
    """The ``docs/`` folder of the quadrig source checkout, for ``quadrig compare --docs``.

    That is the checkout this package is installed from in editable mode, else the current
    directory if it is a checkout (a non-editable install run from inside the repository).
    A plain install has no such folder: then this is an error, not a write into the
    installed package.
    """
    here = package_dir(DOCS).parent
    for root in (here, (cwd or Path.cwd()).resolve()):
        if _is_checkout(root):
            return root / "docs"
    raise QuadrigError("--docs writes into the docs/ folder of a quadrig source checkout, and "
                       "neither this installation nor the current directory is one; use "
                       "--out-dir DIR")
