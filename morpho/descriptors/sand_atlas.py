"""Sand Atlas descriptor tables (CSV): column names, units in the headers, and :func:`read_sand_atlas_csv`."""
import csv
import io
import logging
import os
import re

import numpy as np

from ..io import unit_factor
from .definitions import equivalent_diameter
from .table import DescriptorTable

logger = logging.getLogger("morpho.descriptors")

__all__ = ["SAND_ATLAS_NAMES", "UNIT_FACTORS", "LENGTH_COLUMNS", "PLAUSIBLE_DIAMETER", "parse_header",
           "read_sand_atlas_csv"]


SAND_ATLAS_NAMES = {
    "particle id": "particle_id", "volume": "volume", "equivalent diameter": "equivalent_diameter",
    "major axis length": "major_axis_length", "middle axis length": "middle_axis_length",
    "minor axis length": "minor_axis_length", "true sphericity": "sphericity", "convexity": "convexity",
    "flatness": "flatness", "elongation": "elongation", "compactness": "compactness",
    "aspect ratio": "aspect_ratio",
}
UNIT_FACTORS = {"µm": 1e-6, "um": 1e-6, "μm": 1e-6, "mm": 1e-3, "m": 1.0, "nm": 1e-9}


def parse_header(h):
    """Column key and unit factor of a Sand Atlas header such as ``'Volume (µm^3)'``."""
    m = re.match(r"\s*(.*?)\s*(?:\(([^)]*)\))?\s*$", h)
    name, unit = m.group(1), (m.group(2) or "").strip()
    key = SAND_ATLAS_NAMES.get(name.lower(), re.sub(r"[^0-9a-z]+", "_", name.lower()).strip("_"))
    factor = 1.0
    if unit and unit != "-":
        u = unit.replace("³", "^3").replace("²", "^2")
        power = 1
        if u.endswith("^3"):
            power, u = 3, u[:-2]
        elif u.endswith("^2"):
            power, u = 2, u[:-2]
        if u in UNIT_FACTORS:
            factor = UNIT_FACTORS[u] ** power
        else:
            logger.warning("unknown unit %r in column %r; values kept as they are", unit, h)
    return key, factor


#: Sand Atlas columns that are lengths, with their power (volume m^3, area m^2)
LENGTH_COLUMNS = {"volume": 3, "surface_area": 2, "equivalent_diameter": 1, "major_axis_length": 1,
                   "middle_axis_length": 1, "minor_axis_length": 1}
#: plausible equivalent diameters of a grain (m) when a table's header gives no unit
PLAUSIBLE_DIAMETER = (1e-6, 0.5)


def read_sand_atlas_csv(path, units=None, encoding=None):
    """Read a per-grain descriptor table in the Sand Atlas CSV format, converted to SI units (metres).

    Headers such as ``Equivalent Diameter (µm)`` are mapped to snake_case names (``equivalent_diameter``) and scaled
    by their unit; empty cells become NaN (cells that are not numbers too, counted in a warning). Tables written by
    :meth:`DescriptorTable.to_csv` (snake_case, SI) are read unchanged.
    ``flatness`` and ``elongation`` are derived from the axis lengths when absent.

    Parameters
    ----------
    path : str or os.PathLike
    units : str or float, optional
        Unit of the length columns whose header gives none ("m", "mm", "um", ... or metres per unit). Without it,
        such columns are read as metres only if every grain size lies in :data:`PLAUSIBLE_DIAMETER`
        (1 µm - 0.5 m); otherwise a ``ValueError`` asks for the unit. A unit in the header always wins.
    encoding : str, optional
        Text encoding; by default UTF-8, and a file that is not UTF-8 is read as Latin-1 with a warning.

    Returns
    -------
    DescriptorTable
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"descriptor table not found: {path}")
    with open(path, "rb") as fh:
        raw = fh.read()
    try:
        text = raw.decode(encoding or "utf-8-sig")
    except UnicodeDecodeError as exc:
        if encoding:
            raise ValueError(f"{path}: not {encoding} text ({exc.reason} at byte {exc.start}); pass the file's "
                             f"encoding") from None
        text = raw.decode("latin-1")
        logger.warning("%s is not UTF-8 (byte 0x%02x at %d); read as Latin-1 (ISO-8859-1): pass encoding=... if "
                       "it is another encoding", path, raw[exc.start], exc.start)
    rows = list(csv.reader(io.StringIO(text, newline="")))
    if len(rows) < 2:
        raise ValueError(f"{path}: no data rows")
    header = rows[0]
    cols = {}
    unitless = []
    bad_cells = []
    if units is not None:

        ufac = unit_factor(units)
    for j, h in enumerate(header):
        key, factor = parse_header(h)
        has_unit = bool(re.search(r"\([^)]*\)\s*$", h))
        if key in LENGTH_COLUMNS and not has_unit:
            if units is not None:
                factor = ufac ** LENGTH_COLUMNS[key]
            else:
                unitless.append((key, h))
        vals = []
        for i, r in enumerate(rows[1:], start=2):
            x = r[j].strip() if j < len(r) else ""
            try:
                vals.append(float(x) * factor if x else np.nan)
            except ValueError:
                vals.append(np.nan)
                bad_cells.append((i, h))
        cols[key] = np.array(vals)
    if bad_cells:
        lines = sorted({i for i, _ in bad_cells})
        logger.warning("%s: %d cell(s) in %d row(s) are not numbers and were read as missing (first: line %d, "
                       "column %r)", path, len(bad_cells), len(lines), bad_cells[0][0], bad_cells[0][1])
    if "flatness" not in cols and {"minor_axis_length", "middle_axis_length"} <= set(cols):
        cols["flatness"] = cols["minor_axis_length"] / cols["middle_axis_length"]
    if "elongation" not in cols and {"middle_axis_length", "major_axis_length"} <= set(cols):
        cols["elongation"] = cols["middle_axis_length"] / cols["major_axis_length"]
    if "equivalent_diameter" not in cols and "volume" in cols:
        cols["equivalent_diameter"] = equivalent_diameter(cols["volume"])
    lo, hi = PLAUSIBLE_DIAMETER
    for key, h in unitless:
        v = cols[key]
        size = equivalent_diameter(v) if key == "volume" else np.sqrt(v / np.pi) if key == "surface_area" else v
        size = size[np.isfinite(size)]
        if size.size and (size.min() < lo or size.max() > hi):
            raise ValueError(
                f"{path}: column {h!r} has no unit and its values would be grain sizes of {size.min():.4g} - "
                f"{size.max():.4g} m, outside the plausible {lo:g} - {hi:g} m; give the unit of the table "
                f"(units='um', or --units um on the command line) or write it in the header, e.g. "
                f"'{h.strip()} (µm)'")
    return DescriptorTable(cols)
