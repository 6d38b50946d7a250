"""The broad phase (``dem/_broad.pxi``) for any finite positions: a far-away grain no longer switches the contacts
off, the candidates are exactly the pairs whose bounding spheres plus the skin overlap wherever the grains are,
non-finite positions stop the run with a clear error, and a declared domain reports the grains that leave it."""
import logging
import textwrap

import numpy as np
import pytest

import dem
from dem.cli import main
from dem.scene import build_scene, load_scene

STACK = """
[simulation]
dt = 2e-5
steps = 6000
gravity = [0, 0, -9.81]
damping = 0.3

[materials.grains]
density = 2650
kn = 1e4
friction = 0.0

[[walls]]
type = "plane"
point = [0, 0, 0]
normal = [0, 0, 1]

[[particles]]
radius = 0.004
position = [0, 0, 0.0045]
material = "grains"
[[particles]]
radius = 0.004
position = [0, 0, 0.0130]
material = "grains"
[[particles]]
radius = 0.004
position = [0, 0, 0.0215]
material = "grains"
[[particles]]
radius = 0.004
position = [0, 0, 0.0300]
material = "grains"
"""


def _stack(tmp_path, stray=None, extra=""):
    text = STACK + extra
    if stray is not None:
        text += f'[[particles]]\nradius = 0.004\nposition = {list(stray)}\nmaterial = "grains"\n'
    path = tmp_path / "stack.toml"
    path.write_text(text)
    sim, opts = load_scene(path)
    sim.run(opts["steps"], progress=False)
    return sim


@pytest.mark.parametrize("stray", [(1e20, 0.0, 0.0), (1e5, 1e5, 1e5), (-3e300, 2e300, 1e-300)])
def test_stray_grain_keeps_the_stack(tmp_path, stray):
    ref = _stack(tmp_path)
    sim = _stack(tmp_path, stray)
    z = sim.positions[:4, 2]
    # four 4 mm spheres resting on each other (the weight compresses each contact by under 10 um)
    assert np.allclose(z, [0.004, 0.012, 0.020, 0.028], atol=2e-5)
    # the stray grain takes no part in the stack's contacts: the stack moves exactly as without it
    assert np.array_equal(sim.positions[:4], ref.positions[:4])


def _candidates(sim):
    eng = sim._ensure_engine()
    eng.request_rebuild()
    eng.invalidate_forces()
    eng.prepare()
    c = eng.get_contacts(False)
    sel = c["kind"] == 0
    return set(zip(c["i"][sel].tolist(), c["j"][sel].tolist()))


def _scattered(rng, n_cluster, n_far):
    """A dense cluster of spheres plus far grains at magnitudes 1e-3 .. 1e20 m (some of them in close pairs)."""
    r = rng.uniform(0.5e-3, 1e-3, n_cluster + 2 * n_far)
    cluster = rng.uniform(-6e-3, 6e-3, (n_cluster, 3))
    mag = 10.0 ** rng.uniform(-3, 20, (n_far, 1))
    far = mag * rng.choice([-1.0, 1.0], (n_far, 3)) * rng.uniform(0.2, 1.0, (n_far, 3))
    # a partner next to each far grain: a pair at a distance below, or near, the bounding spheres plus the skin
    mates = far + rng.normal(size=(n_far, 3)) * 1.2e-3
    return np.vstack([cluster, far, mates]), r


@pytest.mark.parametrize("n_cluster", [12, 400])
def test_candidates_are_the_overlapping_bounding_spheres(rng, n_cluster):
    skin = 2e-4
    for trial in range(4):
        x, r = _scattered(rng, n_cluster, 25)
        sim = dem.Simulation(dt=1e-6, gravity=(0, 0, 0), skin=skin, allow_unstable_dt=True)
        mat = dem.Material(density=2650.0, kn=1e3)
        for xi, ri in zip(x, r):
            sim.add_particle(float(ri), xi, material=mat)
        got = _candidates(sim)
        i, j = np.triu_indices(len(x), 1)
        d = np.sqrt(np.sum((x[j] - x[i]) ** 2, axis=1))
        rr = r[i] + r[j] + skin
        need = {(a, b) for a, b in zip(i[d < rr * (1 - 1e-9)].tolist(), j[d < rr * (1 - 1e-9)].tolist())}
        allowed = {(a, b) for a, b in zip(i[d < rr * (1 + 1e-9)].tolist(), j[d < rr * (1 + 1e-9)].tolist())}
        assert len(need) > n_cluster // 4           # the cluster and the far pairs have partners
        assert need <= got, f"trial {trial}: missed pairs {sorted(need - got)[:5]}"
        assert got <= allowed, f"trial {trial}: spurious pairs {sorted(got - allowed)[:5]}"
        sim.threads = 2                                  # the parallel build finds the same list
        assert _candidates(sim) == got


def test_far_grains_keep_the_build_cheap(rng):
    # 2000 grains in a block plus one at 1e12 m: the list build stays within a few times the build without it
    x = np.stack(np.meshgrid(*[np.arange(13) * 2.1e-3] * 3, indexing="ij"), -1).reshape(-1, 3)[:2000]
    times = []
    for far in (None, (1e12, 0.0, 0.0)):
        sim = dem.Simulation(dt=1e-6, gravity=(0, 0, 0), skin=2e-4, allow_unstable_dt=True)
        sim.add_particles(np.tile([1e-3] * 6 + [1, 1], (len(x), 1)), x)
        if far is not None:
            sim.add_particle(1e-3, far)
        eng = sim._ensure_engine()
        eng.prepare()
        eng.reset_timers()
        for _ in range(5):
            _candidates(sim)
        times.append(sim.timings()["t_broad"])
    # without the hashed cells the far grain put all 2000 grains into one cell (2e6 distance tests per build)
    assert times[1] < 10 * times[0] + 0.05


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_position_is_an_error(value):
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, -9.81))
    sim.add_particle(0.01, (0, 0, 0.1))
    sim.add_particle(0.01, (0.1, 0, 0.1))
    sim.run(10)
    sim._engine.arrays["x"][1, 2] = value        # what a blown-up step leaves
    with pytest.raises(ValueError, match=r"particle 1 has a non-finite position"):
        sim.run(10)


def test_blow_up_stops_with_a_clear_error():
    # a time step far above the critical one: a grain squeezed between two planes oscillates with a growing
    # amplitude until its position overflows (before the fix the run went on with NaN positions, silently)
    sim = dem.Simulation(dt=1e-2, gravity=(0, 0, 0), allow_unstable_dt=True)
    mat = dem.Material(density=1.0, kn=1e12)
    sim.add_particle(0.01, (0, 0, 0), material=mat)
    sim.add_wall((0, 0, -0.009), (0, 0, 1), material=mat)
    sim.add_wall((0, 0, 0.0095), (0, 0, -1), material=mat)
    with pytest.raises(ValueError, match="particle 0 has a non-finite position .* the state has blown up"):
        sim.run(1000)
    assert sim.step < 1000


def test_domain_reports_grains_that_leave(caplog):
    sim = dem.Simulation(dt=5e-5, gravity=(0, 0, -9.81), domain=((-1, -1, 0), (1, 1, 0.03)))
    mat = dem.Material(density=2650.0, kn=1e4)
    sim.add_wall((0, 0, 0), (0, 0, 1))
    sim.add_particle(0.004, (0, 0, 0.004), material=mat)                              # rests on the floor
    sim.add_particle(0.004, (0.5, 0, 0.01), velocity=(0, 0, 1.0), material=mat)       # up to 6 cm, back down
    with caplog.at_level(logging.WARNING, logger="dem.simulation"):
        sim.run(3800)                # up to 6 cm and back below 3 cm: flagged at a list build while outside
    assert sim.positions[1, 2] < 0.03
    rep = sim.domain_report()
    assert rep["left"] == 1 and rep["left_indices"] == [1] and rep["outside_now"] == 0
    assert rep["lo"] == [-1.0, -1.0, 0.0] and rep["hi"] == [1.0, 1.0, 0.03]
    msgs = [r.getMessage() for r in caplog.records if "left the declared domain" in r.getMessage()]
    assert len(msgs) == 1 and "#1 at" in msgs[0]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="dem.simulation"):
        sim.run(100)                 # reported once per grain
    assert not [r for r in caplog.records if "left the declared domain" in r.getMessage()]
    # re-declaring the domain clears the flags; no domain: no report
    sim.domain = ((-1, -1, -1), (1, 1, 1))
    assert sim.domain_report()["left"] == 0
    sim.domain = None
    assert sim.domain_report() is None


def test_domain_flags_survive_engine_rebuilds():
    sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0), domain=((-1, -1, -1), (1, 1, 1)))
    sim.add_particle(0.01, (0.95, 0, 0), velocity=(10.0, 0, 0))
    sim.run(2000)
    assert sim.domain_report()["left"] == 1
    sim.add_particle(0.01, (0, 0, 0))            # a new grain rebuilds the engine: the flag is kept
    sim.run(10)
    rep = sim.domain_report()
    assert rep["left_indices"] == [0] and rep["outside_now"] == 1


def test_domain_and_its_flags_are_kept_in_checkpoints(tmp_path, caplog):
    """A restart keeps the declared domain and the grains already flagged (no second warning for them), and runs
    bit-identically to the uninterrupted simulation."""
    def build():
        sim = dem.Simulation(dt=1e-5, gravity=(0, 0, 0), domain=((-1, -1, -1), (1, 1, 1)))
        sim.add_particle(0.01, (0.95, 0, 0), velocity=(10.0, 0, 0))
        sim.add_particle(0.01, (0, 0.95, 0), velocity=(0, 1.0, 0))
        return sim

    ref = build()
    ref.run(2000)
    ref.run(6000)
    sim = build()
    sim.run(2000)
    assert sim.domain_report()["left_indices"] == [0]
    sim.save_checkpoint(tmp_path / "c.npz")
    back = dem.Simulation.load_checkpoint(tmp_path / "c.npz")
    assert back.domain.tolist() == [[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]
    assert back.domain_report()["left_indices"] == [0]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="dem.simulation"):
        back.run(6000)                          # grain 1 leaves now: it alone is newly reported
    msgs = [r.getMessage() for r in caplog.records if "left the declared domain" in r.getMessage()]
    assert len(msgs) == 1 and msgs[0].startswith("1 grain(s)") and "2 in all by step 8000" in msgs[0]
    assert back.domain_report()["left_indices"] == [0, 1] == ref.domain_report()["left_indices"]
    assert np.array_equal(back.positions, ref.positions)
    # a damaged domain record is refused by name
    d = dict(np.load(tmp_path / "c.npz"))
    d["domain_left"] = d["domain_left"][:1]
    np.savez(tmp_path / "bad.npz", **d)
    with pytest.raises(ValueError, match="domain_left"):
        dem.Simulation.load_checkpoint(tmp_path / "bad.npz")


@pytest.mark.parametrize("bad, err", [(((0, 0, 0), (1, 1)), TypeError), (((0, 0, 0), (0, 1, 1)), ValueError),
                                      (((0, 0, np.nan), (1, 1, 1)), ValueError), ("box", TypeError),
                                      ((object(), 1), TypeError)])
def test_domain_validation(bad, err):
    with pytest.raises(err, match="domain"):
        dem.Simulation(dt=1e-5, domain=bad)


def test_scene_domain_table_and_cli_summary(tmp_path, capsys):
    extra = textwrap.dedent("""
        [domain]
        lo = [-0.1, -0.1, 0.0]
        hi = [0.1, 0.1, 0.1]
        """)
    sim = _stack(tmp_path, (0.0, 0.5, 0.0045), extra=extra)
    assert sim.domain_report()["left_indices"] == [4]
    rc = main(["run", str(tmp_path / "stack.toml"), "--steps", "10", "--out", str(tmp_path / "o"), "-q"])
    assert rc == 0
    out = capsys.readouterr().out
    assert '"grains_left_domain": 1' in out and (tmp_path / "o" / "summary.json").exists()
    with pytest.raises(ValueError, match=r"\[domain\]"):
        build_scene({"simulation": {"dt": 1e-5}, "domain": {"lo": [0, 0, 0]},
                     "particles": [{"radius": 0.01, "position": [0, 0, 0]}]})
