"""The master with real pythonfmu FMUs: algorithms against an analytic solution, several
FMU kinds and two instances of one FMU in one process, nested systems, parameter
mappings, connection transformations, multi-rate, observers and manipulators."""
import numpy as np
import pytest
from scipy.linalg import expm

from mm_cosim.cosim import load, run_ssp
from mm_cosim.cosim.writer import SsdWriter, parameter_set_xml

A1, B1, A2, B2 = -1.0, 2.0, -3.0, -1.5  # x1' = A1 x1 + B1 x2 ; x2' = A2 x2 + B2 x1
X0 = (1.0, 0.5)
T_END = 2.0


def coupled(tmp_path, name="coupled", step=0.01, algorithm=None):
    w = SsdWriter(name, stop_time=T_END, step=step, algorithm=algorithm)
    w.component("b1", "resources/first_order.fmu", params={"a": A1, "b": B1, "x0": X0[0]})
    w.component("b2", "resources/first_order.fmu", params={"a": A2, "b": B2, "x0": X0[1]})
    w.connect("b2.y", "b1.u")
    w.connect("b1.y", "b2.u")
    w.write(tmp_path / name)
    return tmp_path / name


def analytic(t):
    a = np.array([[A1, B1], [B2, A2]])
    return np.array([expm(a * ti) @ np.array(X0) for ti in t])


@pytest.fixture(scope="module")
def errors(tmp_path_factory):
    """Max error of both algorithms at h and h/2 (one SSP, the step overridden)."""
    d = coupled(tmp_path_factory.mktemp("coupled"))
    out = {}
    for alg in ("jacobi", "gauss-seidel"):
        for h in (0.02, 0.01):
            r = run_ssp(d, step=h, algorithm=alg)
            x = np.column_stack([r.columns["b1.y"], r.columns["b2.y"]])
            out[alg, h] = float(np.abs(x - analytic(r.columns["time"])).max())
    return out


def test_both_algorithms_converge_at_first_order(errors):
    # each unit integrates exactly but holds its input over the step: O(h) global error
    for alg in ("jacobi", "gauss-seidel"):
        ratio = errors[alg, 0.02] / errors[alg, 0.01]
        assert 1.8 < ratio < 2.2, (alg, errors)
        assert errors[alg, 0.01] < 0.02


@pytest.mark.parametrize("alg", ["jacobi", "gauss-seidel"])
def test_algorithms_follow_their_recurrence_exactly(tmp_path, alg):
    """Jacobi feeds b2 the old b1 output, Gauss-Seidel the new one (b1 steps first)."""
    r = run_ssp(coupled(tmp_path), step=0.01, algorithm=alg, stop_time=0.5)
    h = 0.01
    e1, e2 = np.exp(A1 * h), np.exp(A2 * h)
    g1, g2 = (e1 - 1) / A1, (e2 - 1) / A2
    x1, x2 = [X0[0]], [X0[1]]
    for _ in range(50):
        n1 = e1 * x1[-1] + g1 * B1 * x2[-1]
        src = n1 if alg == "gauss-seidel" else x1[-1]
        x2.append(e2 * x2[-1] + g2 * B2 * src)
        x1.append(n1)
    np.testing.assert_allclose(r.columns["b1.y"], x1, rtol=0, atol=1e-14)
    np.testing.assert_allclose(r.columns["b2.y"], x2, rtol=0, atol=1e-14)
    assert r.manifest["algorithm"] == alg


def test_gauss_seidel_order_follows_the_graph(tmp_path):
    w = SsdWriter("chain", stop_time=0.1, step=0.01)
    w.component("c", "resources/first_order.fmu")
    w.component("b", "resources/first_order.fmu")
    w.component("a", "resources/step_reference.fmu")
    w.connect("a.r", "b.u")
    w.connect("b.y", "c.u")
    w.write(tmp_path)
    assert load(tmp_path, algorithm="gauss-seidel").order == ["a", "b", "c"]
    # a cycle is broken by declaration order
    assert load(coupled(tmp_path), algorithm="gauss-seidel").order == ["b1", "b2"]


def test_several_fmu_kinds_and_two_instances_in_one_process(tmp_path):
    """demo blocks + two first_order instances + two ring blocks + faulty (no fault)."""
    w = SsdWriter("mixed", stop_time=0.5, step=0.005)
    w.component("ref", "resources/step_reference.fmu", params={"t_step": 0.1})
    w.component("pid", "resources/pid_controller.fmu")
    w.component("plant", "resources/msd_plant.fmu")
    w.component("f1", "resources/first_order.fmu", params={"a": -2.0, "b": 2.0})
    w.component("f2", "resources/first_order.fmu", params={"a": -4.0, "b": 4.0})
    w.component("ring1", "resources/ring_block.fmu")
    w.component("ring2", "resources/ring_block.fmu", params={"bias": 0.0})
    w.component("sine", "resources/faulty.fmu")
    w.connect("ref.r", "pid.r")
    w.connect("plant.x", "pid.y")
    w.connect("pid.u", "plant.F")
    w.connect("ref.r", "f1.u")
    w.connect("f1.y", "f2.u")
    for i in range(1, 13):
        w.connect(f"ring1.y[{i}]", f"ring2.u[{i}]")
        w.connect(f"ring2.y[{i}]", f"ring1.u[{i % 12 + 1}]")
    w.write(tmp_path)
    r = run_ssp(tmp_path)
    assert r.status == "complete"
    t = r.columns["time"]
    # f1 is an exact ZOH lag of the step r(t) (r sampled at the step start under Jacobi)
    r_in = np.r_[0.0, r.columns["ref.r"][:-1]]
    x = [0.0]
    for k in range(len(t) - 1):
        x.append(np.exp(-2 * 0.005) * x[-1] + (1 - np.exp(-2 * 0.005)) * r_in[k + 1])
    np.testing.assert_allclose(r.columns["f1.y"], x, atol=1e-12)
    f2 = [0.0]
    for k in range(len(t) - 1):  # f2 is fed f1's output at the step start
        f2.append(np.exp(-4 * 0.005) * f2[-1] + (1 - np.exp(-4 * 0.005)) * r.columns["f1.y"][k])
    np.testing.assert_allclose(r.columns["f2.y"], f2, atol=1e-12)
    assert r.columns["plant.x"][-1] > 0.3
    # the two instances of one FMU keep separate state and parameters
    assert not np.allclose(r.columns["f1.y"], r.columns["f2.y"])
    assert r.columns["ring1.y[1]"][-1] != r.columns["ring2.y[1]"][-1]
    np.testing.assert_allclose(r.columns["sine.y"], np.sin(2 * np.pi * t), atol=1e-12)


def test_nested_system_linear_transformation_and_parameter_mapping(tmp_path):
    (tmp_path / "gains.ssv").write_text(parameter_set_xml({"pole": -5.0, "gain": 1.0}, standalone=True))
    (tmp_path / "map.ssm").write_text(
        '<?xml version="1.0" encoding="UTF-8"?>'
        '<ssm:ParameterMapping version="1.0" xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping"'
        ' xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon">'
        '<ssm:MappingEntry source="pole" target="sub.lag.a"/>'
        '<ssm:MappingEntry source="gain" target="sub.lag.b"><ssc:LinearTransformation factor="5" offset="0"/>'
        '</ssm:MappingEntry></ssm:ParameterMapping>')
    w = SsdWriter("nested", stop_time=0.2, step=0.01)
    w.component("ref", "resources/step_reference.fmu", params={"t_step": 0.0, "final": 1.0})
    sub = w.system("sub", inputs={"cmd": None}, outputs={"out": None})
    sub.component("lag", "resources/first_order.fmu")
    sub.connect("cmd", "lag.u", factor=2.0, offset=0.5)
    sub.connect("lag.y", "out")
    w.component("sink", "resources/first_order.fmu", params={"a": -1e-9, "b": 1.0})
    w.connect("ref.r", "sub.cmd")
    w.connect("sub.out", "sink.u", factor=-1.0)
    w.bind("gains.ssv", mapping="map.ssm")
    w.write(tmp_path)
    r = run_ssp(tmp_path)
    ap = r.manifest["parameters_applied"]
    assert ap["sub.lag.a"]["value"] == -5.0 and ap["sub.lag.b"]["value"] == 5.0
    t = r.columns["time"]
    u = 2.0 * 1.0 + 0.5  # the connection's transformation on the step
    np.testing.assert_allclose(r.columns["sub.lag.y"], u * (1 - np.exp(-5.0 * t)), atol=1e-12)
    # sink integrates -lag.y (Jacobi: one step delay)
    y = r.columns["sub.lag.y"]
    np.testing.assert_allclose(r.columns["sink.y"][-1], -0.01 * y[:-1].sum(), rtol=1e-6)


def test_multirate_step_multiple(tmp_path):
    w = SsdWriter("mr", stop_time=0.1, step=0.001)
    w.component("ref", "resources/step_reference.fmu", params={"t_step": 0.0})
    w.component("slow", "resources/first_order.fmu", params={"a": -10.0, "b": 10.0}, step_multiple=10)
    w.connect("ref.r", "slow.u")
    w.write(tmp_path)
    r = run_ssp(tmp_path)
    y, t = r.columns["slow.y"], r.columns["time"]
    assert r.manifest["step_multiples"] == {"slow": 10}
    # the slow unit's output changes only every 10 master steps, and then equals the
    # exact lag sampled with step 0.01
    changes = np.flatnonzero(np.diff(y)) + 1
    np.testing.assert_array_equal(changes, np.arange(10, 101, 10))
    np.testing.assert_allclose(y[changes], 1 - np.exp(-10.0 * t[changes]), atol=1e-12)
    # overriding the multiple from the API
    r2 = run_ssp(tmp_path, step_multiples={"slow": 1})
    np.testing.assert_allclose(r2.columns["slow.y"], 1 - np.exp(-10.0 * t), atol=1e-12)


class ForceZero:
    """Manipulator: hold plant.F at 0 before t_release (as a fault injector would)."""

    def __init__(self, t_release):
        self.t_release, self.calls = t_release, 0

    def before_step(self, n, t, overrides):
        self.calls += 1
        if t < self.t_release:
            overrides.set("plant.F", 0.0)


def test_manipulator_overrides_and_observers(tmp_path):
    seen = []
    m = ForceZero(0.3)
    r = run_ssp("ssp/demo_pid", stop_time=0.5, params={"ref.t_step": 0.0}, manipulators=[m],
                observers=[lambda t, v: seen.append((t, v["plant.x"]))], record=["plant.*", "pid.u"])
    t, x = r.columns["time"], r.columns["plant.x"]
    assert m.calls == 500 and len(seen) == 501
    # the selection, plus the signals the SSD's metrics need (ref.r)
    assert list(r.columns) == ["time", "plant.x", "plant.v", "pid.u", "ref.r"]
    assert set(r.metrics) >= {"rms_error", "peak_force"}
    assert np.all(x[t <= 0.3 + 1e-9] == 0.0) and x[-1] > 0.05
    assert r.columns["pid.u"][100] > 0  # the controller acts, the override wins
    np.testing.assert_allclose([s[1] for s in seen], x)


def test_real_time_pacing_hook(tmp_path):
    class Pacer:
        def __init__(self):
            self.started, self.waits = 0, []

        def start(self):
            self.started += 1

        def wait(self, n):
            self.waits.append(n)
            return 0.0

    p = Pacer()
    run_ssp("ssp/demo_pid", stop_time=0.02, real_time=p)
    assert p.started == 1 and p.waits == list(range(20))


def test_failing_observer_keeps_results(tmp_path):
    class Boom:
        def on_step(self, n, t, ex):
            if n == 9:
                raise RuntimeError("observer bug")

    with pytest.raises(RuntimeError, match="observer bug") as e:
        run_ssp("ssp/demo_pid", stop_time=0.1, observers=[Boom()], out=tmp_path)
    assert e.value.result.status == "incomplete"
    from mm_cosim.results import read_results

    back = read_results(tmp_path)
    assert back.manifest["error"]["type"] == "RuntimeError" and len(back.columns["time"]) == 11


def test_real_time_with_the_hil_pacer():
    r = run_ssp("ssp/demo_pid", stop_time=0.05, real_time=10.0)
    rt = r.manifest["real_time"]
    assert rt["factor"] == 10.0 and rt["steps"] == 50
