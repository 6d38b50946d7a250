"""Helpers shared by the CT / segmentation test files (not a test module)."""
import numpy as np

from morpho import cli as morpho_cli


def balls(shape=(36, 36, 36), ids=(1, 2), dtype=np.int32):
    """Label image: two separated balls of radius 6 and 5 voxels."""
    lab = np.zeros(shape, dtype=dtype)
    z, y, x = np.mgrid[:shape[0], :shape[1], :shape[2]]
    lab[(z - 18) ** 2 + (y - 18) ** 2 + (x - 10) ** 2 <= 36] = ids[0]
    lab[(z - 18) ** 2 + (y - 18) ** 2 + (x - 25) ** 2 <= 25] = ids[1]
    return lab


def run_morpho(argv, capsys):
    """``morpho`` command line in this process: ``(exit code, stdout, stderr)``."""
    code = morpho_cli.main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err
