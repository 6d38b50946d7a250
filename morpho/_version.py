"""The version of the toolkit, in one place.

``__version__`` here is the single source: ``pyproject.toml`` reads it (``[tool.setuptools.dynamic]``) for the
package metadata, and :mod:`morpho` and :mod:`dem` re-export it. :func:`distribution_version` is what the command
lines print: the installed metadata of ``pse-toolkit`` (what ``pip show`` reports), else ``__version__`` (a source
tree that is not installed).
"""
from importlib import metadata

__version__ = "0.1.0"

#: the distribution name of the toolkit (``pip install pse-toolkit``)
DISTRIBUTION = "pse-toolkit"


def distribution_version():
    """str: ``importlib.metadata.version("pse-toolkit")``, or :data:`__version__` when it is not installed."""

    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return __version__
