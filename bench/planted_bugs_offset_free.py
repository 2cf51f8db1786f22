"""Hand-planted one-line bugs in the plant check, the servo model, the disturbance filter, the target, the
stability check and the plant's actuators, each run against the tests that should catch it (TESTING.md).

    python bench/planted_bugs_offset_free.py      # from the repository root, the venv active

Each bug is written into its file, the tests are run (stopping at the first failure), and the file is
put back whatever happens.  A bug the tests pass on is a survivor.
"""
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
M = [
 ("vehicle/disturbance.py", 'E[states.index(row), j] = roll_sign if row == "phi_dot" else 1.0', 'E[states.index(row), j] = -roll_sign if row == "phi_dot" else 1.0', "tests/vehicle/test_disturbance.py"),
 ("vehicle/disturbance.py", "j = math.floor((t - dead_time) / dt + 1e-9)", "j = math.floor((t - dead_time) / dt + 1e-9) - 1", "tests/vehicle/test_disturbance.py tests/vehicle/test_servo_model.py"),
 ("vehicle/disturbance.py", "self.z = z_prior + K @ (y - C @ z_prior)", "self.z = z_prior + K @ (y - C @ z_prior) * 0.5", "tests/vehicle/test_disturbance.py"),
 ("vehicle/models/servo.py", "A[n:, n:] = -np.eye(r) / tau", "A[n:, n:] = -np.eye(r) / (2 * tau)", "tests/vehicle/test_servo_model.py"),
 ("vehicle/models/servo.py", "E = np.vstack([lm.E @ (np.eye(8) - Gs @ S), S / tau])", "E = np.vstack([lm.E, S / tau])", "tests/vehicle/test_servo_model.py"),
 ("vehicle/targets.py", "Aeq[n:, :n] = Ct", "Aeq[n:, :n] = -Ct", "tests/vehicle/test_targets.py"),
 ("vehicle/targets.py", "rhs = np.hstack([x_ref @ Q.T, np.zeros((N, m)), c, x_ref[:, tracked]])", "rhs = np.hstack([x_ref @ Q.T, np.zeros((N, m)), -c, x_ref[:, tracked]])", "tests/vehicle/test_targets.py"),
 ("vehicle/problem.py", "x0 = propagate(lm0, x0, pieces, float(bank), float(kap.flat[0]), E_d, d_hat, zoh)", "x0 = propagate(lm0, x0, pieces[:1], float(bank), float(kap.flat[0]), E_d, d_hat, zoh)", "tests/vehicle/test_servo_model.py"),
 ("vehicle/commonroad_plant.py", '"v_y": x[10], "phi": -x[6]', '"v_y": (self.p.b * x[15] + self.p.a * x[20]) / (self.p.a + self.p.b), "phi": -x[6]', "tests/vehicle/test_conformance.py::test_commonroad_plants_pass"),
 ("vehicle/conformance.py", "lon, lat = cm * ex + sm * ey, -sm * ex + cm * ey", "lon, lat = cm * ex + sm * ey, -sm * ex - cm * ey", "tests/vehicle/test_conformance.py"),
 ("vehicle/conformance.py", "for s, outer, inner in ((L, (\"fr\", \"rr\"), (\"fl\", \"rl\")), (R, (\"fl\", \"rl\"), (\"fr\", \"rr\"))):\n            for o, i in zip(outer, inner):\n                d = float(np.mean(fz[o][s]) - np.mean(fz[i][s]))", "for s, outer, inner in ((L, (\"fr\", \"rr\"), (\"fl\", \"rl\")), (L, (\"fl\", \"rl\"), (\"fr\", \"rr\"))):\n            for o, i in zip(outer, inner):\n                d = float(np.mean(fz[o][s]) - np.mean(fz[i][s]))", "tests/vehicle/test_conformance.py"),
 ("comparison/stability.py", "xp[self.pose[0]], xp[self.pose[1]] = X - math.sin(h) * e_y, Y + math.cos(h) * e_y", "xp[self.pose[0]], xp[self.pose[1]] = X - math.sin(h) * e_y, Y - math.cos(h) * e_y", "tests/comparison/test_stability.py -m 'not slow'"),
 ("comparison/stability.py", "J[:, i] = (self.F(zp) - self.F(zm)) / (2 * h)", "J[:, i] = (self.F(zp) - self.F(zm)) / h", "tests/comparison/test_stability.py -m 'not slow'"),
 ("comparison/plants.py", "        return ActuatedPlant(plant, act, scenario.dt)\n", "        return plant\n", "tests/comparison/test_offset_free.py -k plant_object"),
]
for f, old, new, tests in M:
    p = ROOT / f
    src = p.read_text()
    assert src.count(old) >= 1, (f, old)
    p.write_text(src.replace(old, new, 1))
    try:
        r = subprocess.run(f"{sys.executable} -m pytest -q -x -p no:cacheprovider {tests}", shell=True, cwd=ROOT,
                           capture_output=True, text=True)
        killed = r.returncode != 0
    finally:
        p.write_text(src)
    print(f"{'killed  ' if killed else 'SURVIVED'} {f}: {new[:90]!r}", flush=True)
