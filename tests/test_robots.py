"""Robot descriptions: data, loader errors, the generated URDF (Pinocchio loads it)."""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from mm_cosim.errors import ConfigError
from mm_cosim.kinematics.frames import dh_modified, rpy_to_matrix, transform
from mm_cosim.robots import available_robots, load_robot
from mm_cosim.robots.description import DATA_DIR
from mm_cosim.robots.urdf import jr2_urdf, spin_lumping

import pinocchio as pin  # noqa: E402  (a main dependency: the nominal model uses it)


def test_all_robots_load():
    assert set(available_robots()) >= {"jr2", "jr2_3r", "prototype", "ftc_platform"}
    dofs = {n: load_robot(n).dof for n in ("jr2", "jr2_3r", "prototype", "ftc_platform")}
    assert dofs == {"jr2": 9, "jr2_3r": 6, "prototype": 6, "ftc_platform": 3}
    assert load_robot("ftc-platform").name == "ftc_platform"


def test_jr2_numbers_from_sources():
    r = load_robot("jr2")
    w, a = r.wheels, r.arm
    assert (w.radius, w.lx, w.ly, w.mass) == (0.127, 0.2225, 0.2045, 6.5)
    assert np.allclose(np.rad2deg(w.roller_angles), [-45, 45, 45, -45])
    assert (a.L_v, a.d_1, r.d_v) == (0.3, 0.258, 0.32)
    assert np.allclose(a.upper, math.radians(175)) and np.allclose(a.lower, -math.radians(175))
    assert np.allclose(a.velocity_limits, [2.5964] * 3 + [3.1105] * 3)
    total = a.base_link.mass + sum(j.link.mass for j in a.joints)
    assert total == pytest.approx(23.526874, abs=1e-6)
    # thesis numbers kept apart (they do not match the AUBO-i5)
    assert r.extras["L_2"] == 0.308 and a.joints[2].a == 0.408


def _urdf_origin(j):
    o = j.find("origin")
    xyz = [float(x) for x in o.get("xyz").split()]
    rpy = [float(x) for x in o.get("rpy").split()]
    return transform(rpy_to_matrix(*rpy), xyz)


def test_aubo_dh_frames_equal_urdf_link_frames():
    """The link inertials are copied from the AUBO URDF, so its link frames must be the DH frames."""
    root = ET.parse(DATA_DIR / "urdf" / "aubo_description_ARCS_aubo_i5.urdf").getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}
    arm = load_robot("jr2").arm
    rng = np.random.default_rng(1)
    for q in rng.uniform(-3, 3, (5, 6)):
        T_dh, T_u = np.eye(4), np.eye(4)
        for js, qi in zip(arm.joints, q):
            T_dh = T_dh @ dh_modified(js.alpha, js.a, js.offset + qi, js.d)
            T_u = T_u @ _urdf_origin(joints[js.name]) @ transform(rpy_to_matrix(0, 0, qi))
            assert np.abs(T_dh - T_u).max() < 1e-12, js.name
    T0 = np.eye(4)
    for js in arm.joints:
        T0 = T0 @ dh_modified(js.alpha, js.a, js.offset, js.d)
    assert np.allclose(T0[:3, 3], [0.0, -0.2155, 1.0085], atol=1e-12)  # robot-data.md


def test_user_robot_by_path_and_extends(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text('extends = "jr2"\nname = "mine"\n[wheels]\ndiameter = 0.2\n[base]\nmass = 100.0\n')
    r = load_robot(p)
    assert r.name == "mine" and r.wheels.radius == 0.1 and r.base.inertial.mass == 100.0
    assert r.wheels.inertia_spin == 0.05242 and r.arm.n == 6      # inherited
    r2 = load_robot("ftc_platform", overrides={"wheels.diameter": 0.253})
    assert r2.wheels.radius == pytest.approx(0.1265)
    assert r2.wheels.inertia_spin == pytest.approx(0.5 * 0.4 * 0.1265 ** 2)  # derived from R


def test_loaded_files_are_parsed_once_but_edits_show(tmp_path):
    """A process parses each robot file once (sweep workers load their robots every run),
    yet a file rewritten at once with the same size gives the new values, and changing
    what one load returned does not change the next."""
    from mm_cosim.robots import description as D

    p = tmp_path / "mine.toml"
    p.write_text('extends = "jr2"\nname = "mine"\n[base]\nmass = 100.0\n')
    a, b = load_robot(p), load_robot(p)
    assert repr(a) == repr(b) and a.base.inertial.mass == 100.0
    assert p.read_bytes() in D._TOML_CACHE                       # parsed once, kept by content
    p.write_text('extends = "jr2"\nname = "mine"\n[base]\nmass = 200.0\n')  # same size, same instant
    assert load_robot(p).base.inertial.mass == 200.0
    doc = D._read_toml(p)
    doc["base"]["mass"] = -1.0
    assert D._read_toml(p)["base"]["mass"] == 200.0
    p.write_bytes(b'name = "\xff"\n')
    with pytest.raises(ConfigError, match="not valid TOML") as e:
        load_robot(p)
    assert e.value.source == str(p)


@pytest.mark.parametrize("text, element, words", [
    ('extends = "jr2"\n[wheels]\nlx = "wide"\n', "wheels.lx", "expected a number"),
    ('extends = "jr2"\n[wheels]\nlx = -0.1\n', "wheels.lx", "> 0"),
    ('extends = "jr2"\n[wheels]\nroller_angles_deg = [45, 45]\n', "wheels.roller_angles_deg", "4 numbers"),
    ('extends = "jr2"\n[wheels]\ndiameter = 0.2\nradius = 0.1\n', "wheels.radius", "exactly one"),
    ('extends = "jr2"\n[arm]\nhome_deg = [0, 0, 0, 0, 0, 200]\n', "arm.home_deg", "limits"),
    ('name = "x"\n[base]\nlength = 1.0\n', "base.width", "missing"),
    ('extends = "no_such_robot"\n', "no_such_robot", "unknown robot"),
    ('name = "x" [oops', None, "not valid TOML"),
    ('extends = "bad.toml"\n', "extends", "circular"),
    ('extends = "jr2"\n[wheels]\nraduis = 0.1\n', "wheels.raduis", "unknown key; valid: diameter"),
    ('extends = "jr2"\n[arm.base_link.inertia]\nizx = 0.0\n', "arm.base_link.inertia.izx", "unknown key"),
])
def test_bad_files_name_file_and_key(tmp_path, text, element, words):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_robot(p)
    msg = str(e.value)
    assert words in msg
    if element is not None:
        assert e.value.element == element and element in msg
    if "unknown robot" not in words:
        assert e.value.source == str(p) and str(p) in msg


def test_bad_link_inertia(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('extends = "jr2"\n[arm]\n' + "".join(
        '[[arm.joints]]\nalpha_deg = 0\na = 0\nd = 0\nlower_deg = -1\nupper_deg = 1\nvelocity = 1\n'
        'effort = 1\nlink = { mass = 1.0, com = [0, 0, 0], inertia = { ixx = 1.0, iyy = 0.1, izz = 0.1 } }\n'
        for _ in range(6)))
    with pytest.raises(ConfigError, match="not a physical inertia") as e:
        load_robot(p)
    assert e.value.element == "arm.joints[1].link.inertia"
    with pytest.raises(ConfigError, match="unknown robot"):
        load_robot("jr3")
    with pytest.raises(ConfigError, match="not found"):
        load_robot(tmp_path / "missing.toml")


@pytest.mark.parametrize("name", ["jr2", "jr2_3r", "prototype", "ftc_platform"])
def test_urdf_loads_in_pinocchio(name):
    d = load_robot(name)
    model = pin.buildModelFromXML(jr2_urdf(d))
    assert model.nq == model.nv == d.dof
    m_s, _ = spin_lumping(d)
    arm_mass = 0.0 if d.arm is None else (d.arm.base_link.mass if d.arm.base_link else 0.0) + \
        sum(j.link.mass for j in d.arm.joints)
    total = d.base.inertial.mass + 4 * d.wheels.mass + arm_mass
    data = model.createData()
    M = pin.crba(model, data, pin.neutral(model))
    # translating the base moves every body and the lumped spin mass
    assert M[0, 0] == pytest.approx(total + m_s, rel=1e-12)
    assert M[1, 1] == pytest.approx(total + m_s, rel=1e-12)


def test_wheel_spin_lumping_is_IsBtB():
    """M(with spin) - M(without spin) = I_s BᵀB on the base block, zero elsewhere, at any pose."""
    d = load_robot("jr2")
    d0 = load_robot("jr2", overrides={"wheels.inertia_spin": 1e-300})
    m1 = pin.buildModelFromXML(jr2_urdf(d))
    m0 = pin.buildModelFromXML(jr2_urdf(d0))
    B = d.wheels.allocation_matrix()
    expect = np.zeros((9, 9))
    expect[:3, :3] = d.wheels.inertia_spin * B.T @ B
    rng = np.random.default_rng(2)
    for q in rng.uniform(-2, 2, (3, 9)):
        dM = pin.crba(m1, m1.createData(), q) - pin.crba(m0, m0.createData(), q)
        dM = np.triu(dM) + np.triu(dM, 1).T
        # the wheel's own axle inertia is a rigid part of the (non-spinning) wheel body and
        # only enters roll/pitch, which the planar base cannot do
        assert np.abs(dM - expect).max() < 1e-9


def test_command_line_show_and_urdf(tmp_path, capsys):
    from mm_cosim.robots.__main__ import main
    out = tmp_path / "jr2.urdf"
    assert main(["urdf", "jr2", "-o", str(out)]) == 0
    assert pin.buildModelFromXML(out.read_text()).nq == 9
    bad = tmp_path / "bad.toml"
    bad.write_text('extends = "jr2"\n[wheels]\nlx = -1\n')
    assert main(["show", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "wheels.lx" in err and "Traceback" not in err
    assert main(["show", "jr2"]) == 0 and "AUBO-i5, 6 joints" in capsys.readouterr().out
