"""Energy balance and rate check of the triaxial shear on a tiny specimen (scripts/triaxial_checks.py at size)."""
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))


@pytest.mark.parametrize("shape", ["sphere", "pse"])
def test_wall_work_balances_dissipation_and_stored_energy(shape):
    from triaxial_checks import energy_terms
    from triaxial_paper import PREP_FRICTION, library

    from dem.geomech.config import TriaxialConfig
    from dem.geomech.stages import consolidate, expansion_packing, shear

    cfg = TriaxialConfig(n=40, strain=0.01, dt="auto", friction_consolidation=PREP_FRICTION[shape], log_every=100)
    sim = expansion_packing(library(shape, 40, 0), 40, cfg)
    sim, cres = consolidate(sim, cfg)
    rows = []
    e0 = sim.energies()
    s2, res = shear(sim, cfg, progress=lambda ev: rows.append(ev["row"]) if ev.get("row") is not None else None)
    e = energy_terms(e0, s2.energies())
    # the walls did work on the specimen, most of it stored or dissipated; the books close within 1%
    assert e["wall_work"] > 0 and e["dissipated"] > 0 and e["delta_elastic"] > 0
    assert abs(e["relative_residual"]) < 0.01
    assert e["delta_potential"] == 0.0          # no gravity in the element test
    # the logged inertial number is the quasi-static measure rate d sqrt(rho / p) and the axial strain reached
    inert = np.array([r["inertial_number"] for r in rows], dtype=float)
    assert np.nanmax(inert) < 2e-3
    assert rows[-1]["eps_z"] == pytest.approx(0.01, rel=1e-2)
