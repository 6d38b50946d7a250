"""``morpho fit --refine``: the orthogonal refinement chosen from the command line and recorded per grain."""
import json

import numpy as np
import pytest

from morpho import PolySuperellipsoid
from morpho.cli import main


@pytest.fixture(scope="module")
def cloud(tmp_path_factory):
    g = PolySuperellipsoid((1.2, 0.8, 1.0, 0.7, 0.9, 0.6), eps1=0.7, eps2=1.3)
    rng = np.random.default_rng(3)
    pts = g.sample_surface(2000, seed=3) if hasattr(g, "sample_surface") else np.asarray(g.mesh(40).sample(2000))
    pts = pts + rng.normal(0.0, 0.01, pts.shape)
    p = tmp_path_factory.mktemp("cloud") / "g.xyz"
    np.savetxt(p, pts)
    return p


def _grain(path):
    doc = json.loads(path.read_text())
    return doc["grains"][0]


def test_refine_orthogonal_from_the_cli(cloud, tmp_path):
    assert main(["fit", str(cloud), "-o", str(tmp_path / "o.json"), "--refine", "orthogonal", "--no-progress"]) == 0
    g = _grain(tmp_path / "o.json")
    assert g["extra"]["refine"] == "orthogonal"
    # the noise estimate of the orthogonal residuals recovers the applied noise (0.01 per coordinate)
    assert 0.008 < g["extra"]["noise_std"] < 0.012
    assert main(["fit", str(cloud), "-o", str(tmp_path / "n.json"), "--refine", "none", "--no-progress"]) == 0
    assert "refine" not in _grain(tmp_path / "n.json")["extra"]
    # the accurate preset refines by default; --refine none switches it off
    assert main(["fit", str(cloud), "-o", str(tmp_path / "a.json"), "--preset", "accurate", "--refine", "none",
                 "--no-progress"]) == 0
    assert "refine" not in _grain(tmp_path / "a.json")["extra"]


def test_refine_rejects_unknown_values(cloud, tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["fit", str(cloud), "-o", str(tmp_path / "o.json"), "--refine", "normal"])
    assert "invalid choice" in capsys.readouterr().err
