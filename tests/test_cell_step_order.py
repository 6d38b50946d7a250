"""A step with a compiled cell updater (YADE's order, dem/_upd_common.pxi): one contact evaluation per step (the
updater's new gradient acts from the kick on; no second evaluation, which gave every tangential spring a second
increment), and the proofs reused across steps stay valid in a deforming cell (an image pair's motion bound
includes the image's motion with the cell, dem/_cell.pxi: cell_image_motion)."""
import numpy as np

import dem
from dem.cell import PeriodicCell
from dem.updaters import CellServo, CellStrainRate

from test_periodic import _gas


def _sliding_pair(updater):
    """Two spheres pressed together across the cell boundary (an image contact), one sliding tangentially."""
    cell = PeriodicCell((0, 0, 0), (0.1, 0.1, 0.1))
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0), cell=cell, reuse=False)
    mat = dem.Material(density=2600.0, kn=1e4, kt=5e3, restitution=1.0, friction=0.8)
    # touching through the x faces (gap 1e-6 m), approaching at 0.05 m/s, sliding at 0.02 m/s along y
    sim.add_particle(0.01, (0.0100005, 0.05, 0.05), material=mat, velocity=(0.0, 0.02, 0.0))
    sim.add_particle(0.01, (0.0899995, 0.05, 0.05), material=mat, velocity=(0.05, 0.0, 0.0))
    if updater:
        sim.add_updater(CellStrainRate())       # fires every step, the gradient stays 0
    return sim


def test_cell_updater_gives_one_tangential_increment_per_step():
    """A cell updater that leaves the gradient at 0 changes nothing: the tangential spring grows by kt vt dt once
    per step, as without it (with the second evaluation it grew twice as fast)."""
    a, b = _sliding_pair(False), _sliding_pair(True)
    for s in (a, b):
        s.run(50, progress=False)
    fa, fb = a.contacts()["force"], b.contacts()["force"]
    assert len(fa) == len(fb) == 1 and abs(fa[0, 1]) > 1e-3
    np.testing.assert_array_equal(fa, fb)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.velocities, b.velocities)


def test_cell_servo_evaluates_each_pair_once_per_step():
    """Slot evaluations per step (every stage outcome counted) equal the candidate list's pair slots."""
    rng = np.random.default_rng(5)
    sim = _gas(rng, PeriodicCell((0, 0, 0), (0.05, 0.05, 0.05)), n=60, speed=0.1)
    sim.reuse = False
    sim.add_updater(CellServo(stress=2e3, gain=1e-4, max_strain_rate=1.0))
    sim.run(20, progress=False)
    sim.reset_timings()
    for _ in range(5):
        nb = sim.timings()["nbuild"]
        n0 = sum(sim.stage_counts()["pair"][k] for k in _STAGES)
        slots = int(np.sum(sim.state.prepared().export_list()["kind"] == 0))
        sim.run(1, progress=False)
        n1 = sum(sim.stage_counts()["pair"][k] for k in _STAGES)
        if sim.timings()["nbuild"] == nb:
            assert n1 - n0 == slots


_STAGES = ("bounding_sphere", "obb", "direction_bound", "cached_direction", "gap_skip", "narrow_separated",
           "narrow_contact")


def _sheared(reuse, seed=3):
    rng = np.random.default_rng(seed)
    sim = _gas(rng, PeriodicCell((0, 0, 0), (0.05, 0.05, 0.05)), n=100, pse_fraction=0.7, speed=0.2)
    sim.reuse = reuse
    # compression in x and z, a fast simple shear xy: the images move with the cell by ~1e-5 m per step
    sim.add_updater(CellStrainRate(rates=(-2.0, 0.0, -2.0), shear=(20.0, 0.0, 0.0)))
    return sim


def test_deforming_cell_exact_reuse_is_bit_identical():
    """Gap skips and carried certificates in a compressed and sheared cell: the same contacts and bit-identical
    trajectories as without them, and both kinds of reuse happened (image pairs included)."""
    sims = [_sheared(("gaps", "certificates")), _sheared(False)]
    for _ in range(15):
        keys = []
        for sim in sims:
            sim.run(40, progress=False)
            c = sim.contacts()
            keys.append(sorted(zip(c["i"].tolist(), c["j"].tolist(), map(tuple, c["image"].tolist()))))
        assert keys[0] == keys[1]
    assert any(any(k[2]) for k in keys[0])          # image contacts among them
    np.testing.assert_array_equal(sims[0].positions, sims[1].positions)
    np.testing.assert_array_equal(sims[0].quaternions, sims[1].quaternions)
    np.testing.assert_array_equal(sims[0].cell.matrix, sims[1].cell.matrix)
    st, st_off = (s.stage_counts()["pair"] for s in sims)
    assert st["gap_skip"] > 0 and st["certificates_reused"] > 0
    assert st_off["gap_skip"] == st_off["certificates_reused"] == 0
    assert st["narrow_contact"] == st_off["narrow_contact"]


def test_image_motion_bound_bounds_the_image_motion():
    """For every image slot: the net displacement of the partner's image (x_j + h n) since a list build is at most
    the partner's motion bound plus ``sum_a |n_a| cell_motion_a``, and the cell term is not vacuous."""
    sim = _sheared(True)
    sim.run(30, progress=False)
    eng = sim.state.prepared()
    checked = 0
    for _ in range(5):
        eng.request_rebuild()
        sim.run(1, progress=False)
        d0 = eng.export_list()
        x0 = sim.positions
        h0 = sim.cell.matrix
        sim.run(25, progress=False)
        d1 = eng.export_list()
        if len(d1["i"]) != len(d0["i"]) or np.any(d1["motion"] < d0["motion"]):
            continue                                # a rebuild in between: the bounds restarted
        img = d0["image"][d0["kind"] == 0]
        j = d0["j"][d0["kind"] == 0]
        sel = np.any(img != 0, axis=1)
        x1, h1 = sim.positions, sim.cell.matrix
        net = np.linalg.norm((x1[j[sel]] + img[sel] @ h1.T) - (x0[j[sel]] + img[sel] @ h0.T), axis=1)
        cell_part = np.abs(img[sel]) @ (d1["cell_motion"] - d0["cell_motion"])
        bound = (d1["motion"] - d0["motion"])[j[sel]] + cell_part
        assert np.all(net <= bound * (1 + 1e-9))
        assert np.all(cell_part > 0) and np.max(np.linalg.norm(img[sel] @ (h1 - h0).T, axis=1) / cell_part) > 0.5
        checked += int(np.sum(sel))
    assert checked > 0


def test_reuse_sees_images_that_move_with_the_cell_alone():
    """Grains at rest in the lab frame while the cell shears (every velocity set to 0 once the gradient is on): the
    particles' motion bounds stay 0 and only the images move, so only the cell term of an image pair's bound keeps
    its gap skips honest. Same contacts and bit-identical trajectories as without reuse."""
    sims = [_sheared(("gaps", "certificates"), seed=4), _sheared(False, seed=4)]
    for sim in sims:
        sim.run(1, progress=False)
        sim.set_velocities(np.zeros((sim.n_particles, 3)), np.zeros((sim.n_particles, 3)))
    seen = 0
    for _ in range(30):
        keys = []
        for sim in sims:
            sim.run(10, progress=False)
            c = sim.contacts()
            keys.append(sorted(zip(c["i"].tolist(), c["j"].tolist(), map(tuple, c["image"].tolist()))))
        assert keys[0] == keys[1]
        seen += sum(1 for k in keys[0] if any(k[2]))
    assert seen > 0                                   # image contacts were made (the images hit resting grains)
    np.testing.assert_array_equal(sims[0].positions, sims[1].positions)
    assert sims[0].stage_counts()["pair"]["gap_skip"] > 0
