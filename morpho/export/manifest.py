"""Export manifests and the ``--force`` removal of stale files.

The formats that write one file per grain (stl, ply, obj, lammps, liggghts-multisphere) also write a manifest,
``.morpho-export-<fmt>.json`` in the folder of the per-grain files (:meth:`ExportFormat.manifest_path`), listing
the files written there. With ``replace`` (``morpho export --force``), after a successful export the files that a
previous export of the same format to the same folder wrote and this one did not are removed; only files listed in
that manifest, inside its folder, are ever removed, never other files and never an input of the running command.
"""
import json
import logging
import os

from .. import _atomic
from ..atomic import atomic_write_text

logger = logging.getLogger(__name__)

__all__ = ["MANIFEST_FORMAT", "read_manifest", "update_manifest"]

MANIFEST_FORMAT = "morpho-export-manifest"


def read_manifest(path, fmt):
    """Relative file names listed by the manifest at ``path`` for ``fmt`` ([] when absent or unreadable)."""
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except (OSError, ValueError, RecursionError):
        return []
    if not isinstance(doc, dict) or doc.get("format") != MANIFEST_FORMAT or doc.get("export_format") != fmt:
        return []
    files = doc.get("files")
    if not isinstance(files, list):
        return []
    return [f for f in files if isinstance(f, str) and f]


def _inside(path, root):
    """Whether ``path`` (not following a final link) lies strictly inside folder ``root``."""
    parent = os.path.realpath(os.path.dirname(os.path.abspath(path)))
    root = os.path.realpath(root)
    return os.path.commonpath([parent, root]) == root and os.path.basename(path) not in ("", ".", "..")


def update_manifest(manifest, fmt, files, n_grains, replace):
    """Write the manifest of this export; with ``replace`` remove the previous export's files not written now.

    Returns the removed paths."""
    root = os.path.dirname(manifest)
    pol = _atomic.active_policy()
    new = []
    for f in files:
        if not _inside(f, root):
            continue  # e.g. the liggghts input beside its NAME_clumps folder: always the same name
        rel = os.path.relpath(os.path.abspath(f), root)
        if rel not in new:
            new.append(rel)
    removed, kept = [], []
    for rel in read_manifest(manifest, fmt):
        if rel in new:
            continue
        p = os.path.normpath(os.path.join(root, rel))
        if os.path.isabs(rel) or not _inside(p, root) or os.path.basename(p) == os.path.basename(manifest):
            logger.warning("export manifest %s lists %r outside its folder; ignored", manifest, rel)
            continue
        if not (os.path.isfile(p) or os.path.islink(p)):
            continue  # gone, or a folder now: not ours to remove
        if not replace or (pol is not None and pol.input_of(p) is not None):
            kept.append(rel)
            continue
        os.remove(p)
        removed.append(p)
    if removed:
        logger.info("export %s: removed %d file(s) of the previous export no longer written", fmt, len(removed))
    if pol is not None and pol.input_of(manifest) is not None:
        logger.warning("export manifest %s is an input of this command; not written", manifest)
        return removed
    doc = {"format": MANIFEST_FORMAT, "version": 1, "export_format": fmt, "n_grains": int(n_grains),
           "files": new + kept}
    with _atomic.no_output_policy():  # the manifest is the export's own bookkeeping, replaced on every export
        atomic_write_text(manifest, json.dumps(doc, indent=1) + "\n")
    return removed
