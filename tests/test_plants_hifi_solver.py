"""The rolling-disc plant's solver settings (plant_models/hifi.py): one Newton Jacobian
serves many steps (Exudyn's SolveSteps would compute one per communication step) without
changing the solution beyond the Newton tolerance; the faster defaults (newton_tolerance
1e-2, contact_iterations 1) agree with the strict settings in steady motion, and their
Newton error is small against the 1 ms step's own error; bad values are refused by name.
Speed itself is measured by bench/bench_plants.py, not here."""
from __future__ import annotations


import numpy as np
import pytest

from mm_cosim.errors import ConfigError

STEPS = 400
H = 1e-3


def _run(**params):
    """Velocity mode: a combined motion, a payload pick at step 150, a command step at 200."""
    from plant_models.jr2_hifi import JR2HifiPlant

    b = JR2HifiPlant(actuator_mode="velocity", **params)
    b.initialize(0.0)
    B = b.spec().allocation()
    out = []
    for k in range(STEPS):
        xi_d = np.array([0.10, -0.05, 0.10]) if k < 200 else np.array([0.20, 0.05, -0.10])
        b.u["wheel_cmd"][:] = B @ xi_d
        b.u["joint_cmd"][:] = np.linspace(0.2, -0.2, 6) if k < 200 else 0.0
        if k == 150:
            b.u["payload_mass"][:] = 2.0
        b.do_step(k * H, H)
        out.append(np.concatenate([b.y["eta"], b.y["xi"], b.y["wheel_speed"]]))
    return b, np.array(out)


@pytest.fixture(scope="module")
def defaults():
    return _run()


@pytest.fixture(scope="module")
def converged():
    """Newton converged to 1e-8 with a fresh Jacobian at every step (contact iterations: default)."""
    return _run(jacobian_steps=1, newton_tolerance=1e-8)


def test_kept_jacobian_gives_the_solution_of_fresh_jacobians():
    bf, yf = _run(jacobian_steps=1, newton_tolerance=1e-5)
    bk, yk = _run(newton_tolerance=1e-5)  # one Jacobian for up to 200 steps (default)
    jf = bf.model.solver.it.newtonJacobiCount
    jk = bk.model.solver.it.newtonJacobiCount
    assert bk.model.jacobian_reuse and not bf.model.jacobian_reuse
    assert jf >= STEPS  # a new Jacobian at every SolveSteps call (Exudyn's default)
    assert jk <= STEPS // 10, jk  # every 200 steps + the payload change + poor convergence
    # same equations, same tolerance: the solutions differ by the Newton tolerance only
    assert np.abs(yk - yf).max() < 1e-4, np.abs(yk - yf).max()


def test_default_newton_error_is_small_against_the_step_error(defaults, converged):
    """newton_tolerance 1e-2 (relative to the predictor's residual, ~30 N here) with the
    kept Jacobian: mostly one Newton iteration per step. Its difference to the converged
    solution is measured against the 1 ms step's own error (converged vs h = 0.25 ms, strict)."""
    b, y = defaults
    _, yc = converged
    _, yr = _run(jacobian_steps=1, newton_tolerance=1e-8, contact_iterations=5, max_internal_step=0.25e-3)

    def rms(a):
        return float(np.sqrt(np.mean(a ** 2)))

    it = b.model.solver.it
    assert it.newtonStepsCount < 1.3 * STEPS, it.newtonStepsCount / STEPS  # measured 1.18 per step
    # measured: twist 3.1e-5 vs 3.0e-3 m/s, wheel speeds 3.5e-4 vs 8.2e-2 rad/s (RMS), pose 4e-6 m
    for cols in (slice(9, 12), slice(18, 22)):  # twist u, v, r; wheel speeds
        err, step_err = rms(y[:, cols] - yc[:, cols]), rms(yc[:, cols] - yr[:, cols])
        assert err < 0.05 * step_err, (cols, err, step_err)
    assert np.abs(y[:, :3] - yc[:, :3]).max() < 1e-4


def test_fast_defaults_agree_with_strict_settings_in_steady_motion(defaults):
    _, y = defaults  # defaults for Jacobian reuse, tolerance and contact iterations
    _, ys = _run(jacobian_steps=1, newton_tolerance=1e-8, contact_iterations=5)
    # steady parts of both motions: body twist within 1 % of its size, pose within 1 mm
    for win in (slice(100, 150), slice(330, 400)):
        xi, xis = y[win, 9:12].mean(axis=0), ys[win, 9:12].mean(axis=0)
        assert np.linalg.norm(xi - xis) < 0.01 * np.linalg.norm(xis), (xi, xis)
    assert np.abs(y[:, :3] - ys[:, :3]).max() < 1e-3


@pytest.mark.parametrize("name, value", [("jacobian_steps", 0), ("newton_tolerance", 0.0),
                                         ("contact_iterations", 0)])
def test_bad_solver_settings_are_refused_by_name(name, value):
    from plant_models.jr2_hifi import JR2HifiPlant

    b = JR2HifiPlant(**{name: value})
    with pytest.raises(ConfigError) as e:
        b.initialize(0.0)
    assert e.value.element == name


def test_stepped_from_another_thread_it_keeps_the_user_function_and_the_results():
    """libcosim and Dask step FMUs from worker threads: the kept Jacobian (a Python
    user function inside SolveSteps) still runs there, and the outputs are the same as
    from the main thread, bit for bit."""
    import threading

    from plant_models.jr2_hifi import JR2HifiPlant

    def run(in_thread: bool):
        b = JR2HifiPlant(actuator_mode="velocity")
        b.initialize(0.0)
        b.u["wheel_cmd"][:] = 1.0
        out = []

        def work():
            for k in range(20):
                b.do_step(k * H, H)
            out.append(b.y["xi"].copy())

        if in_thread:
            th = threading.Thread(target=work)
            th.start()
            th.join(timeout=120)  # hang guard
        else:
            work()
        return b, out

    b, main = run(False)
    bt, other = run(True)
    assert other, "the step from another thread did not finish"
    assert bt.model.jacobian_reuse and bt.model.solver.it.newtonJacobiCount < 20
    np.testing.assert_array_equal(other[0], main[0])
    assert np.isfinite(other[0]).all() and other[0][0] > 0
