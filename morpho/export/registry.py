"""The registry of export formats: one :class:`ExportFormat` per name (trimesh's ``exchange`` is the model).

Each format module of :mod:`morpho.export` registers its formats when imported (``register_format(...)`` at its
end); :func:`morpho.export.export_library` and the ``morpho export`` command look a format up here, so a new format
is one new module plus one line importing it in ``morpho/export/__init__.py`` (or, outside the package, one
:func:`register_format` call before the export).

An entry declares everything the package and the command line need to know:

* ``writer(library, output, **options)`` writes the files and returns an info dict with at least ``files``
  (every path written);
* ``options``: the writer keywords that ``morpho export`` passes from its command-line options
  (:data:`CLI_OPTIONS` names the ones the command offers);
* ``extensions`` and ``default_name``: the main file's name endings and its name when ``output`` is a folder;
* ``targets(library, output) -> (files, folders)``: the paths an export will write, claimed by the command before
  anything is written (default: the one main file, ``_common.single_file_targets``);
* ``manifest_folder(output)``: for formats that write one file per grain, the folder of those files, where the
  manifest ``.morpho-export-<name>.json`` is kept (:mod:`morpho.export.manifest`); None for single-file formats.
"""
import dataclasses
import logging
import os
from typing import Callable, Optional

from . import _common

logger = logging.getLogger(__name__)

__all__ = ["ExportFormat", "CLI_OPTIONS", "register_format", "unregister_format", "get_format", "format_names"]

#: writer keywords the ``morpho export`` command can pass (each from the command-line option of the same name,
#: ``progress`` from ``--no-progress``, ``shape`` from ``--lammps-shape``)
CLI_OPTIONS = ("n_spheres", "steps", "young", "seed", "clump", "workers", "progress", "shape", "restitution",
               "resolution")


@dataclasses.dataclass(frozen=True)
class ExportFormat:
    """One export format (see the module docstring for the fields)."""

    name: str
    writer: Callable
    description: str = ""
    options: tuple = ()
    extensions: tuple = ()
    default_name: Optional[str] = None
    targets: Optional[Callable] = None
    manifest_folder: Optional[Callable] = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name or self.name != self.name.strip() or "/" in self.name:
            raise ValueError(f"an export format needs a non-empty name without blanks at its ends or '/', "
                             f"got {self.name!r}")
        if not callable(self.writer):
            raise TypeError(f"export format {self.name!r}: writer must be callable, got {type(self.writer).__name__}")
        for field in ("targets", "manifest_folder"):
            v = getattr(self, field)
            if v is not None and not callable(v):
                raise TypeError(f"export format {self.name!r}: {field} must be callable or None")
        object.__setattr__(self, "options", tuple(self.options))
        object.__setattr__(self, "extensions", tuple(self.extensions))
        unknown = [o for o in self.options if o not in CLI_OPTIONS]
        if unknown:
            raise ValueError(f"export format {self.name!r}: options {unknown} are not offered by 'morpho export' "
                             f"(it offers {', '.join(CLI_OPTIONS)})")

    def planned_outputs(self, library, output):
        """``(files, folders)`` an export of ``library`` to ``output`` will write."""
        if self.targets is not None:
            return self.targets(library, output)
        return _common.single_file_targets(output, self.default_name)

    def manifest_path(self, output):
        """Path of the manifest of an export to ``output`` (:mod:`morpho.export.manifest`), None for single-file
        formats."""
        if self.manifest_folder is None:
            return None
        return os.path.join(os.path.abspath(self.manifest_folder(os.fspath(output))),
                            f".morpho-export-{self.name}.json")


_REGISTRY = {}


def register_format(fmt, replace=False):
    """Add an :class:`ExportFormat` under its name (``replace`` to override an existing one); returns it."""
    if not isinstance(fmt, ExportFormat):
        raise TypeError(f"register_format needs an ExportFormat, got {type(fmt).__name__}")
    if fmt.name in _REGISTRY and not replace:
        raise ValueError(f"export format {fmt.name!r} is already registered (pass replace=True to override it)")
    _REGISTRY[fmt.name] = fmt
    logger.debug("export format %r registered", fmt.name)
    return fmt


def unregister_format(name):
    """Remove a format (e.g. one a test registered); returns its entry."""
    try:
        return _REGISTRY.pop(name)
    except KeyError:
        raise ValueError(f"unknown export format {name!r}") from None


def format_names():
    """Names of the registered formats, in registration order (tuple)."""
    return tuple(_REGISTRY)


def get_format(name):
    """The :class:`ExportFormat` of ``name``; ValueError naming the registered formats otherwise."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown export format {name!r}; choose from {', '.join(_REGISTRY)}") from None
