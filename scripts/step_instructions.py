"""Time (CPU) the steps of a saved checkpoint: the workload for side-by-side callgrind counts of two builds.

Usage (one build per tree, same checkpoint; instructions do not depend on the machine's load)::

    PYTHONPATH=TREE OMP_NUM_THREADS=1 valgrind --tool=callgrind \
        --toggle-collect='*pf_3dem_7_engine_6Engine_*run' \
        python scripts/step_instructions.py build/bench_dem/pse_500_s0.npz 30

(toggle on the implementation ``__pyx_pf_...Engine_<k>run``: the Python wrapper ``__pyx_pw_...`` ends in a tail
call, so collecting on it counts a few dozen instructions only.)

The collected instructions cover ``20 + steps`` steps (20 untimed warm-up steps, then the timed ones).
"""
import sys, time, json
import dem
path = sys.argv[1]
sim = dem.Simulation.load_checkpoint(path)
sim.run(20)
n = sim.n_particles
steps = int(sys.argv[2])
t0 = time.process_time()
sim.run(steps)
t = time.process_time() - t0
print(json.dumps({"us": 1e6 * t / (n * steps), "file": dem.__file__}))
