"""Cemented contacts: the parallel bond (dem/_law_bond_pc.pxd, dem/bonds.py; Potyondy & Cundall 2004)."""
import math

import numpy as np
import pytest

import dem
from dem import _engine_testing, bonds
from dem.geomech.config import TriaxialConfig
from dem.geomech.logs import read_log
from dem.geomech.triaxial import run_triaxial
from morpho.library import OTTAWA_20_30, GrainLibrary

R = 1e-3          # sphere radius (m)
KN = 1e5          # contact stiffness (N/m); the derived bond normal stiffness kn A equals it
RHO = 2650.0


def _mat(**kw):
    base = dict(density=RHO, kn=KN, friction=0.0, restitution=1.0)
    base.update(kw)
    return dem.Material(**base)


def _pair(material, shape=None, gap=-1e-9, dt=1e-7, along=(1.0, 0.0, 0.0), quaternion=(1.0, 0.0, 0.0, 0.0)):
    """Two equal grains touching along ``along`` (overlap -gap), bonded; returns (sim, distance at bonding)."""
    shape = [R] * 6 + [1.0, 1.0] if shape is None else shape
    u = np.asarray(along, float)
    reach = shape[0]
    sim = dem.Simulation(dt=dt, gravity=(0.0, 0.0, 0.0))
    sim.add_particle(shape, (0.0, 0.0, 0.0), quaternion=quaternion, material=material)
    sim.add_particle(shape, tuple((2 * reach + gap) * u), quaternion=quaternion, material=material)
    assert sim.bond_contacts() == 1
    return sim, float(np.linalg.norm(sim.positions[1] - sim.positions[0]))


def _dist(sim):
    return float(np.linalg.norm(sim.positions[1] - sim.positions[0]))


def _state(sim):
    return bonds.bond_table(sim.state.contacts)


def _meff():
    m = RHO * 4.0 / 3.0 * math.pi * R ** 3
    return 0.5 * m


# ------------------------------------------------------------------------------------------ the law itself
def test_reference_matches_compiled_law():
    rng = np.random.default_rng(7)
    broke = held = 0
    for _ in range(300):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        hist = np.zeros(11)
        hist[0] = 1.0
        hist[1] = rng.normal() * 1e-2
        hist[2:5] = rng.normal(size=3) * 1e-2
        hist[2:5] -= (hist[2:5] @ n) * n
        hist[5:8] = rng.normal(size=3) * 1e-6
        hist[8] = 1e-3 * rng.uniform(0.5, 1.5)
        hist[9] = 10 ** rng.uniform(9, 11)
        hist[10] = hist[9] * rng.uniform(0.3, 1.0)
        args = (1e-6, n, rng.normal(size=3) * 0.1, rng.normal(size=3) * 50, rng.normal(size=3) * 50, hist,
                10 ** rng.uniform(3, 5), 10 ** rng.uniform(3, 5))
        f, tq, fn, e, diss, h = _engine_testing.bond_law(*args)
        ref = bonds.bond_parallel(*args)
        st = h[0]
        assert st == ref["hist"][0]
        np.testing.assert_allclose(h, ref["hist"], rtol=1e-10, atol=1e-18)
        np.testing.assert_allclose(f, ref["force"], rtol=1e-10, atol=1e-18)
        np.testing.assert_allclose(tq, ref["torque"], rtol=1e-10, atol=1e-24)
        assert fn == pytest.approx(ref["fn"], rel=1e-10, abs=1e-18)
        assert e == pytest.approx(ref["elastic"], rel=1e-10, abs=1e-24)
        assert diss == pytest.approx(ref["dissipated"], rel=1e-7, abs=1e-20)
        broke += st == 2
        held += st == 1
    assert broke > 20 and held > 20     # both branches exercised


def test_law_breaks_on_either_stress_and_only_when_intact():
    n = np.array([1.0, 0.0, 0.0])
    h = np.zeros(11)
    h[0], h[8], h[9], h[10] = 1.0, 1e-3, 1e10, 1e10
    area = math.pi * 1e-6
    z = np.zeros(3)

    def state(vrel, sigma_c, tau_c):
        out = _engine_testing.bond_law(1e-6, n, vrel, z, z, h, sigma_c, tau_c)
        return out[5][0], out[2]
    # separating at 1 m/s for 1 us: tension Fn = -kn A 1e-6, sigma = 1e4 Pa
    st, fn = state((1.0, 0.0, 0.0), 1.01e4, 1e9)
    assert st == 1.0 and fn == pytest.approx(-1e10 * area * 1e-6)
    assert state((1.0, 0.0, 0.0), 0.99e4, 1e9) == (2.0, 0.0)
    # sliding at 1 m/s: tau = 1e4 Pa
    assert state((0.0, 1.0, 0.0), 1e9, 1.01e4)[0] == 1.0
    assert state((0.0, 1.0, 0.0), 1e9, 0.99e4) == (2.0, 0.0)
    # broken or absent bonds do nothing
    for st in (0.0, 2.0):
        h[0] = st
        out = _engine_testing.bond_law(1e-6, n, (1.0, 0.0, 0.0), z, z, h, 1.0, 1.0)
        assert out[5][0] == st and not np.any(out[0]) and out[2] == 0.0


# ------------------------------------------------------------------------------------------ a bonded pair
def _pull(sim, v0, steps, every=10):
    """Pull the pair apart along x at +-v0 (once, free flight after) and record (distance, normal force)."""
    sim.set_velocities(np.array([[-v0, 0.0, 0.0], [v0, 0.0, 0.0]]))
    out = []
    for _ in range(steps // every):
        sim.run(every)
        c = sim.contacts()
        out.append((_dist(sim), float(c["normal_force"][0]) if len(c["i"]) else 0.0, _state(sim)["state"].copy()))
    return out


def test_bonded_pair_holds_in_tension_below_strength():
    v0 = 0.01
    kbar = KN                                   # derived: the bond's normal stiffness kn A equals the contact's
    peak = 2 * v0 * math.sqrt(_meff() / kbar)   # largest extension (energy of the relative motion)
    area = math.pi * R ** 2
    sim, d0 = _pair(_mat(bond_strength_normal=3 * kbar * peak / area, bond_strength_shear=1e9), dt=2e-8)
    rec = _pull(sim, v0, 15000, every=50)
    ext = np.array([d - d0 for d, _, _ in rec])
    fn = np.array([f for _, f, _ in rec])
    assert all(st.tolist() == [1] for _, _, st in rec)
    # the pair oscillates about its bonded length and stays together
    assert ext.max() == pytest.approx(peak, rel=0.02)
    assert ext.min() < 0.2 * peak
    # force ~ stiffness x extension while apart (tension: negative normal force), to within the lag of the
    # incremental update (the relative velocity 2 v0 times dt); set_velocities re-evaluates the forces of the
    # bonded state with the new velocities: one more increment of 2 v0 dt
    apart = ext > 0.05 * peak
    np.testing.assert_allclose(fn[apart], -kbar * (ext[apart] + 2 * v0 * sim.dt), rtol=1e-3,
                               atol=2 * kbar * 2 * v0 * sim.dt)


def test_bonded_pair_breaks_above_strength_for_good():
    v0 = 0.01
    peak = 2 * v0 * math.sqrt(_meff() / KN)
    area = math.pi * R ** 2
    sigma_c = 0.5 * KN * peak / area
    sim, d0 = _pair(_mat(bond_strength_normal=sigma_c, bond_strength_shear=1e9))
    rec = _pull(sim, v0, 1500)
    ext = np.array([d - d0 for d, _, _ in rec])
    states = [st.tolist() for _, _, st in rec]
    k = states.index([2])
    assert all(s == [1] for s in states[:k])
    # it broke at the strength: the extension at break is sigma_c A / kn, the tension then drops to zero
    assert ext[k - 1] < sigma_c * area / KN <= ext[k] + 1e-12
    assert all(f == 0.0 for _, f, _ in rec[k:])
    assert np.all(np.diff(ext[k:]) > 0)          # free flight apart
    # pushed back together: they collide (contact repulsion) and separate again, the bond never re-forms
    sim.set_velocities(np.array([[v0, 0.0, 0.0], [-v0, 0.0, 0.0]]))
    dist, push = [], []
    for _ in range(int(4 * ext[-1] / (2 * v0) / sim.dt) // 20 + 20):
        sim.run(20)
        c = sim.contacts()
        dist.append(_dist(sim))
        push.append(float(c["normal_force"].max()) if c["normal_force"].size else 0.0)
    assert min(dist) < 2 * R and max(push) > 0.0
    assert dist[-1] > dist[-2] > 2 * R
    assert bonds.bond_counts(sim.state.contacts) == {"intact": 0, "broken": 1}
    assert sim.contacts()["normal_force"].size == 0


def test_bonded_pair_breaks_in_shear():
    v0 = 0.01
    area = math.pi * R ** 2
    sim, d0 = _pair(_mat(bond_strength_normal=1e15, bond_strength_shear=2e3))
    sim.set_velocities(np.array([[0.0, -v0, 0.0], [0.0, v0, 0.0]]))
    taus = []
    for _ in range(400):
        sim.run(5)
        t = _state(sim)
        if t["state"][0] == 2:
            break
        mn = t["moment"][0] @ np.array([1.0, 0.0, 0.0])
        taus.append(np.linalg.norm(t["shear_force"][0]) / area + abs(mn) * R / (0.5 * math.pi * R ** 4))
    assert t["state"][0] == 2 and not np.any(t["shear_force"][0])
    assert max(taus) <= 2e3 and max(taus) > 0.9 * 2e3
    # the same motion with a strong bond holds
    sim2, _ = _pair(_mat(bond_strength_normal=1e15, bond_strength_shear=1e9))
    sim2.set_velocities(np.array([[0.0, -v0, 0.0], [0.0, v0, 0.0]]))
    sim2.run(5 * len(taus) + 50)
    assert _state(sim2)["state"].tolist() == [1]


def test_bonded_pse_pair_holds():
    shape = [1.3 * R, 1.3 * R, R, 0.9 * R, 0.8 * R, 0.8 * R, 0.7, 0.8]
    v0 = 0.01
    sim, d0 = _pair(_mat(bond_strength_normal=1e9, bond_strength_shear=1e9), shape=shape)
    m = sim.masses[0]
    t = _state(sim)
    assert t["radius"][0] == pytest.approx((3 * m / (4 * math.pi * RHO)) ** (1 / 3))
    rec = _pull(sim, v0, 3000)
    ext = np.array([d - d0 for d, _, _ in rec])
    assert all(st.tolist() == [1] for _, _, st in rec)
    peak = 2 * v0 * math.sqrt(0.5 * m / KN)
    assert 0.5 * peak < ext.max() < 2.0 * peak       # held: the bond pulled the pair back
    assert ext.min() < 0.3 * peak
    fn = np.array([f for _, f, _ in rec])
    assert fn.min() < -0.5 * KN * peak               # it carried tension


# ------------------------------------------------------------------------------------------ persistence
def test_bond_survives_rebuilds_beyond_the_skin():
    # an unbreakable, soft bond: the grains part far beyond bounding spheres + skin and are pulled back
    area = math.pi * R ** 2
    kbar = 0.05                                  # N/m
    mat = _mat(bond_strength_normal=math.inf, bond_strength_shear=math.inf, bond_normal_stiffness=kbar / area,
               bond_shear_stiffness=kbar / area)
    sim, d0 = _pair(mat, dt=5e-6)
    v0 = 0.15
    peak = 2 * v0 * math.sqrt(_meff() / kbar)
    assert peak > 2 * R                          # far beyond the skin (0.3 R)
    nb0 = sim.state.scalars["nbuild"]
    period = 2 * math.pi * math.sqrt(_meff() / kbar)
    sim.set_velocities(np.array([[-v0, 0.0, 0.0], [v0, 0.0, 0.0]]))
    sim.run(int(0.25 * period / sim.dt))
    assert _dist(sim) - d0 == pytest.approx(peak, rel=0.02)
    assert sim.state.scalars["nbuild"] > nb0 + 2
    sim.run(int(0.25 * period / sim.dt))
    assert _dist(sim) - d0 < 0.1 * peak          # pulled back
    assert _state(sim)["state"].tolist() == [1]
    # a rigid translation of the bonded pair at speed: many rebuilds, the bond carries nothing more
    sim, d0 = _pair(_mat(bond_strength_normal=1e9, bond_strength_shear=1e9))
    nb0 = sim.state.scalars["nbuild"]
    sim.set_velocities(np.array([[5.0, 1.0, 0.0], [5.0, 1.0, 0.0]]))
    sim.run(2000)
    assert sim.state.scalars["nbuild"] > nb0 + 5
    t = _state(sim)
    assert t["state"].tolist() == [1] and abs(t["normal_force"][0]) < 1e-6 * KN * R


def test_bond_checkpoint_continues_bit_identically(tmp_path):
    sim, _ = _pair(_mat(bond_strength_normal=1e9, bond_strength_shear=1e9, friction=0.3))
    sim.set_velocities(np.array([[-0.01, 0.002, 0.0], [0.01, 0.0, 0.001]]))
    sim.run(150)
    path = str(tmp_path / "bond.npz")
    sim.save_checkpoint(path)
    back = dem.Simulation.load_checkpoint(path)
    sim.run(300)
    back.run(300)
    assert np.array_equal(sim.positions, back.positions)
    assert np.array_equal(sim.angular_velocities, back.angular_velocities)
    a, b = _state(sim), _state(back)
    for key in ("state", "normal_force", "shear_force", "moment"):
        assert np.array_equal(a[key], b[key])
    assert a["state"].tolist() == [1] and a["normal_force"][0] != 0.0


def test_measure_counts_bonds():
    mat = _mat(bond_strength_normal=1e9, bond_strength_shear=1e9)
    sim = dem.Simulation(dt=1e-7, gravity=(0.0, 0.0, 0.0))
    for x in range(4):
        sim.add_particle([R] * 6 + [1.0, 1.0], (x * (2 * R - 1e-8), 0.0, 0.0), material=mat)
    sim.add_particle([R] * 6 + [1.0, 1.0], (0.0, 5 * R, 0.0), material=mat)
    assert sim.bond_contacts() == 3
    assert sim.bond_contacts() == 0               # bonded already
    m = dem.measure.measure(sim, volume=1e-6)
    assert (m["bonds_intact"], m["bonds_broken"]) == (3, 0)
    assert bonds.bond_counts(sim.contacts()) == {"intact": 3, "broken": 0}


def test_no_bond_materials_build_nothing():
    sim = dem.Simulation(dt=1e-7, gravity=(0.0, 0.0, 0.0))
    sim.add_particle([R] * 6 + [1.0, 1.0], (0.0, 0.0, 0.0), material=_mat())
    sim.add_particle([R] * 6 + [1.0, 1.0], (2 * R - 1e-8, 0.0, 0.0), material=_mat())
    sim.run(1)
    assert "bond" not in sim.contacts()
    with pytest.raises(ValueError, match="bond strengths"):
        sim.bond_contacts()
    assert bonds.bond_counts(sim.contacts()) == {"intact": 0, "broken": 0}
    with pytest.raises(ValueError, match="bond_strength_normal"):
        _mat(bond_strength_normal=-1.0)


# ------------------------------------------------------------------------------------------ a cemented specimen
def test_broken_bonds_rise_through_the_peak_of_a_bonded_triaxial(tmp_path):
    lib = GrainLibrary.from_distribution(200, seed=1, eps1=1.0, eps2=1.0, aspect_y=1.0, aspect_z=1.0,
                                         eccentricity=0.5, length_x=1.0, size=OTTAWA_20_30)
    cfg = TriaxialConfig(n=200, bonded=True, bond_strength_normal=2e5, bond_strength_shear=2e5, dt=5e-4,
                         strain=0.015, strain_rate=0.02, log_every=100, checkpoint_every=100000,
                         expansion_growth_steps=300, expansion_relax_steps=200, consolidation_max_steps=30000)
    summary = run_triaxial(lib, tmp_path / "tri", cfg)
    log = read_log(tmp_path / "tri" / "log.csv")
    shear = np.asarray(log["stage"]) == "shear"
    q = np.asarray(log["q"], float)[shear]
    intact = np.asarray(log["bonds_intact"], int)[shear]
    broken = np.asarray(log["bonds_broken"], int)[shear]
    bonded = summary["stages"]["bonds"]["bonded"]
    assert bonded > 300 and broken[0] == 0
    assert np.all(intact + broken == bonded)              # a bond only ever goes intact -> broken
    assert np.all(np.diff(broken) >= 0)
    k = int(np.argmax(q))
    assert 2 <= k < len(q) - 3                              # a peak inside the shear
    assert broken[k - 2] < broken[k] < broken[-1]           # bonds break before, at and after the peak
    assert broken[-1] > 0.5 * bonded


def test_bond_across_a_periodic_boundary_survives_rebuilds_beyond_the_skin():
    # the soft unbreakable bond of the test above, its pair straddling the cell boundary: the kept slot's image
    # is recomputed at every rebuild, whatever the wrap does to the two grains
    area = math.pi * R ** 2
    kbar, v0, side = 0.05, 0.15, 0.02
    mat = _mat(bond_strength_normal=math.inf, bond_strength_shear=math.inf, bond_normal_stiffness=kbar / area,
               bond_shear_stiffness=kbar / area)
    sim = dem.Simulation(dt=5e-6, gravity=(0.0, 0.0, 0.0), cell=dem.PeriodicCell((0.0, 0.0, 0.0), (side,) * 3))
    sim.add_particle([R] * 6 + [1.0, 1.0], (0.5 * R, 0.01, 0.01), material=mat)
    sim.add_particle([R] * 6 + [1.0, 1.0], (side + 0.5 * R - (2 * R - 1e-9), 0.01, 0.01), material=mat)
    assert sim.bond_contacts() == 1

    def dist():
        d = sim.positions[1] - sim.positions[0]
        return float(np.linalg.norm(d - side * np.round(d / side)))
    d0 = dist()
    peak = 2 * v0 * math.sqrt(_meff() / kbar)
    period = 2 * math.pi * math.sqrt(_meff() / kbar)
    nb0 = sim.state.scalars["nbuild"]
    sim.set_velocities(np.array([[v0, 0.0, 0.0], [-v0, 0.0, 0.0]]))
    sim.run(int(0.25 * period / sim.dt))
    assert dist() - d0 == pytest.approx(peak, rel=0.02)
    assert sim.state.scalars["nbuild"] > nb0 + 2
    sim.run(int(0.25 * period / sim.dt))
    assert dist() - d0 < 0.1 * peak
    assert _state(sim)["state"].tolist() == [1]


def test_bonded_cluster_energy_balance_and_thread_independence():
    # a 3 x 3 x 2 block of touching spheres, bonded, shaken: the bonds stretch, bend, twist and some break; the
    # energy balance closes (stored + kinetic + dissipated, the breaks releasing their stored energy) and two
    # threads give the bits of one
    def run(threads):
        mat = _mat(bond_strength_normal=1e4, bond_strength_shear=1e4, friction=0.3, restitution=0.8)
        sim = dem.Simulation(dt=5e-8, gravity=(0.0, 0.0, 0.0), threads=threads)
        for ix in range(3):
            for iy in range(3):
                for iz in range(2):
                    sim.add_particle([R] * 6 + [1.0, 1.0], ((2 * R - 1e-9) * ix, (2 * R - 1e-9) * iy,
                                                           (2 * R - 1e-9) * iz), material=mat)
        assert sim.bond_contacts() == 33
        rng = np.random.default_rng(3)
        sim.set_velocities(rng.normal(size=(18, 3)) * 0.01, rng.normal(size=(18, 3)) * 20.0)
        e0 = sim.energies()["total"]
        sim.run(3000)
        return sim, e0
    sim, e0 = run(1)
    e = sim.energies()
    counts = bonds.bond_counts(sim.state.contacts)
    assert counts["intact"] + counts["broken"] == 33 and 0 < counts["broken"] < 33
    assert e["elastic"] > 0 and e["dissipated"] > 0
    assert e["total"] == pytest.approx(e0, rel=2e-3)
    sim2, _ = run(2)
    assert np.array_equal(sim.positions, sim2.positions)
    assert np.array_equal(sim.angular_momenta, sim2.angular_momenta)


def test_pairs_bond_only_between_materials_with_both_strengths():
    cement = _mat(bond_strength_normal=1e6, bond_strength_shear=1e6, name="cement")
    half = _mat(bond_strength_normal=1e6, name="half")          # no shear strength: never bonds
    sim = dem.Simulation(dt=1e-7, gravity=(0.0, 0.0, 0.0))
    for x, m in ((0.0, cement), (1.0, cement), (2.0, half), (3.0, _mat(name="plain"))):
        sim.add_particle([R] * 6 + [1.0, 1.0], (x * (2 * R - 1e-8), 0.0, 0.0), material=m)
    assert sim.bond_contacts() == 1
    t = _state(sim)
    assert t["state"][(t["i"] == 0) & (t["j"] == 1)].tolist() == [1]
    assert np.count_nonzero(t["state"]) == 1
