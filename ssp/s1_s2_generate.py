"""Writes the S1/S2 systems ssp/s1_* and ssp/s2_* (SystemStructure.ssd + parameter sets).

    python ssp/s1_s2_generate.py

The committed XML is the product; edit this script and rerun it instead of hand-editing
the ~200 scalar connections. ``traj.home`` is the jr2_3r plant's initial EE pose at its
default ``eta0`` (computed here from the plant block, so the path starts where the robot is).
"""
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent
N = 3
NQ = 6

def conns(ports):
    out = []
    for name, size, kind in ports:
        names = [name] if size == 1 else [f"{name}[{i}]" for i in range(1, size + 1)]
        for n in names:
            unit = "kg" if name in ("payload", "payload_mass") else "rad/s" if name == "wheel_speed" else "1"
            out.append(f'          <ssd:Connector name="{n}" kind="{kind}"><ssc:Real unit="{unit}"/></ssd:Connector>')
    return "\n".join(out)

def links(a, pa, b, pb, size):
    if size == 1:
        return [f'      <ssd:Connection startElement="{a}" startConnector="{pa}" endElement="{b}" endConnector="{pb}"/>']
    return [f'      <ssd:Connection startElement="{a}" startConnector="{pa}[{i}]" endElement="{b}" endConnector="{pb}[{i}]"/>'
            for i in range(1, size + 1)]

TRAJ = [("pose_d", 6, "output"), ("vel_d", 6, "output"), ("acc_d", 6, "output"), ("payload", 1, "output"), ("wrench", 6, "output")]
CTRL = [("pose_d", 6, "input"), ("vel_d", 6, "input"), ("acc_d", 6, "input"), ("eta", NQ, "input"), ("xi", NQ, "input"),
        ("ee_pose", 6, "input"), ("wheel_cmd", 4, "output"), ("joint_cmd", N, "output")]
PLANT = [("wheel_cmd", 4, "input"), ("joint_cmd", N, "input"), ("payload_mass", 1, "input"), ("wrench", 6, "input"),
         ("eta", NQ, "output"), ("xi", NQ, "output"), ("wheel_speed", 4, "output"), ("ee_pose", 6, "output"),
         ("eta_meas", NQ, "output"), ("xi_meas", NQ, "output"), ("ee_pose_meas", 6, "output")]

def ssd(name, comment, traj_block, ctrl_block, sets, stop, t_from, plant_block="jr2_3r_plant", step=0.001,
        extra_metrics=""):
    c = []
    for p in ("pose_d", "vel_d", "acc_d"):
        c += links("traj", p, "ctrl", p, 6)
    c += links("plant", "eta_meas", "ctrl", "eta", NQ)
    c += links("plant", "xi_meas", "ctrl", "xi", NQ)
    c += links("plant", "ee_pose_meas", "ctrl", "ee_pose", 6)
    c += links("ctrl", "wheel_cmd", "plant", "wheel_cmd", 4)
    c += links("ctrl", "joint_cmd", "plant", "joint_cmd", N)
    c += links("traj", "payload", "plant", "payload_mass", 1)
    c += links("traj", "wrench", "plant", "wrench", 6)
    connections = "\n".join(c)
    return f'''<?xml version="1.0" encoding="UTF-8"?>
<!-- {comment}
     traj -> ctrl (desired pose/velocity/acceleration), plant measurements -> ctrl,
     ctrl wheel/joint torques -> plant, traj payload/disturbance wrench -> plant.
     Parameter sets: {", ".join(s + ".ssv" for s in sets)} (conditions). FMUs are built on demand from fmus/. -->
<ssd:SystemStructureDescription version="1.0" name="{name}"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
    xmlns:mm="urn:mm-cosim:ssp:1">
  <ssd:System name="{name}">
    <ssd:ParameterBindings>
      <ssd:ParameterBinding source="{sets[0]}.ssv"/>
    </ssd:ParameterBindings>
    <ssd:Elements>
      <ssd:Component name="traj" source="resources/{traj_block}.fmu" type="application/x-fmu-sharedlibrary">
        <ssd:Connectors>
{conns(TRAJ)}
        </ssd:Connectors>
      </ssd:Component>
      <ssd:Component name="ctrl" source="resources/{ctrl_block}.fmu" type="application/x-fmu-sharedlibrary">
        <ssd:Connectors>
{conns(CTRL)}
        </ssd:Connectors>
      </ssd:Component>
      <ssd:Component name="plant" source="resources/{plant_block}.fmu" type="application/x-fmu-sharedlibrary">
        <ssd:Connectors>
{conns(PLANT)}
        </ssd:Connectors>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
{connections}
    </ssd:Connections>
    <ssd:Annotations>
      <ssc:Annotation type="org.mm-cosim.metrics">
        <!-- one wrapper element: the SSP schema allows a single child per ssc:Annotation -->
        <mm:Metrics>
          <mm:Tracking desired="traj.pose_d" actual="plant.ee_pose" t_from="{t_from}"/>
          <mm:Metric name="position" kind="tracking_position" desired="traj.pose_d" actual="plant.ee_pose"/>
          <mm:Metric name="orientation" kind="tracking_orientation" desired="traj.pose_d" actual="plant.ee_pose"/>
          <mm:Metric name="peak_wheel_speed" kind="peak_abs" signal="plant.wheel_speed"/>
          <mm:Metric name="peak_wheel_torque" kind="peak_abs" signal="ctrl.wheel_cmd"/>
          <mm:Metric name="peak_joint_torque" kind="peak_abs" signal="ctrl.joint_cmd"/>{extra_metrics}
        </mm:Metrics>
      </ssc:Annotation>
    </ssd:Annotations>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0.0" stopTime="{stop}">
    <ssd:Annotations>
      <ssc:Annotation type="org.mm-cosim.experiment">
        <mm:Experiment step="{step}" algorithm="jacobi"/>
      </ssc:Annotation>
    </ssd:Annotations>
  </ssd:DefaultExperiment>
</ssd:SystemStructureDescription>
'''

#: enumeration parameters of the blocks (mm_cosim.blocks.Param choices): FMI Integers
ENUMS = {"path": ("pickplace", "circle", "eight"), "actuator_mode": ("velocity", "torque")}


def ssv(name, comment, params):
    lines = []
    for k, v in params:
        if isinstance(v, str) and k.split(".")[-1] in ENUMS:  # enumerations: Integer, 1-based
            code = ENUMS[k.split(".")[-1]].index(v) + 1
            lines.append(f'    <ssv:Parameter name="{k}"><ssv:Integer value="{code}"/></ssv:Parameter><!-- {v} -->')
        elif isinstance(v, str):
            lines.append(f'    <ssv:Parameter name="{k}"><ssv:String value="{v}"/></ssv:Parameter>')
        elif isinstance(v, bool):
            lines.append(f'    <ssv:Parameter name="{k}"><ssv:Boolean value="{str(v).lower()}"/></ssv:Parameter>')
        elif isinstance(v, int) and (k.endswith("seed") or k.split(".")[-1].startswith("act_")):
            lines.append(f'    <ssv:Parameter name="{k}"><ssv:Integer value="{v}"/></ssv:Parameter>')
        elif isinstance(v, (list, tuple)):
            for i, x in enumerate(v, 1):
                lines.append(f'    <ssv:Parameter name="{k}[{i}]"><ssv:Real value="{x!r}"/></ssv:Parameter>')
        else:
            lines.append(f'    <ssv:Parameter name="{k}"><ssv:Real value="{float(v)!r}"/></ssv:Parameter>')
    body = "\n".join(lines)
    return f'''<?xml version="1.0" encoding="UTF-8"?>
<!-- {comment} -->
<ssv:ParameterSet version="1.0" name="{name}"
    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues">
  <ssv:Parameters>
{body}
  </ssv:Parameters>
</ssv:ParameterSet>
'''

def _home():
    from plant_models.jr2_3r import JR23RPlant

    b = JR23RPlant()
    b.initialize(0.0)
    return [round(float(x), 9) for x in b.y["ee_pose"]], [float(x) for x in b.p["eta0"]]


HOME, ETA0 = (json.loads(sys.argv[1]), json.loads(sys.argv[2])) if len(sys.argv) > 2 else _home()

S1 = {"s1_npid_estimator": ("npid_estimator_controller", "NPID + uncertainty estimator (thesis eq. 4.1)"),
      "s1_npid": ("npid_controller", "NPID without the estimator (eq. 4.1, Ko = 0)"),
      "s1_lpid": ("lpid_controller", "linear task-space PID (LPID baseline)"),
      "s1_ctc": ("ctc_controller", "task-space computed torque (CTC baseline)")}
S2 = {"s2_backstepping": ("backstepping_controller", "conventional backstepping (thesis eq. 4.17)"),
      "s2_adaptive_backstepping": ("adaptive_backstepping_controller", "adaptive backstepping + disturbance observer (eq. 4.18, 4.33-4.34)")}

def common_plant(friction, noise):
    return [("plant.actuator_mode", "torque"), ("plant.friction_factor", friction),
            ("plant.noise_sigma", noise), ("plant.noise_seed", 1), ("plant.eta0", ETA0)]

S1_GAINS = {"s1_npid_estimator": [("ctrl.Gamma", 3.0), ("ctrl.Kc", 20.0), ("ctrl.gamma", 1.2), ("ctrl.Ko", 20.0)],
            "s1_npid": [("ctrl.Gamma", 3.0), ("ctrl.Kc", 20.0), ("ctrl.gamma", 1.2)],
            "s1_lpid": [("ctrl.Gamma", 3.0), ("ctrl.Kc", 20.0)],
            "s1_ctc": [("ctrl.Gamma", 3.0)]}
# Tuned gains (differential evolution on the ideal condition, one set per law for every
# condition): `mm-cosim tune ssp/sweeps/tune_<system>.toml -j 2` (spec, bounds, seed and
# budget in the spec; runs/tune/<name>/tune.json has the history). The thesis' gains stay in
# the *_thesis (S1) and *_k3 (S2) parameter sets. None: not tuned (the thesis' gains ship).
# S1: ITAE sum on the ideal task A (25 s, h = 2 ms), start -> best, runs
S1_TUNED = {
    # 0.1511 -> 0.009773, 32 runs
    "s1_npid_estimator": [("ctrl.Gamma", 5.931211984950655), ("ctrl.Kc", 17.042094025138887),
                          ("ctrl.gamma", 0.7416570848271212), ("ctrl.Ko", 15.746538637494984)],
    # 0.2848 -> 0.01362, 24 runs
    "s1_npid": [("ctrl.Gamma", 4.437848070956157), ("ctrl.Kc", 19.312829767230717),
                ("ctrl.gamma", 0.7029538426291204)],
    # 0.1404 -> 0.04362, 24 runs
    "s1_lpid": [("ctrl.Gamma", 5.788187040805326), ("ctrl.Kc", 18.192017665267024)],
    # 33.06 -> 9.585, 20 runs
    "s1_ctc": [("ctrl.Gamma", 5.842045661191088)]}
S2_TUNED = {
    # ITAE sum 20.61 -> 1.276 (ideal, 20 s eight, h = 2 ms), 42 runs
    "s2_backstepping": [("ctrl.K1", 14.468088675898587), ("ctrl.K2", 13.921847732902766)],
    # ITAE sum 0.2178 -> 0.001651, 42 runs
    "s2_adaptive_backstepping": [("ctrl.K1", 13.596022335183072), ("ctrl.K2", 11.802392454493578),
                                 ("ctrl.K3", 29.953335101295743)]}

def _gain_note(tuned, spec):
    if tuned is None:
        return ""
    g = ", ".join(f"{k.split('.')[1]} = {v:.4g}" for k, v in tuned)
    return f" Gains tuned by differential evolution on the ideal condition (ssp/sweeps/{spec}.toml): {g}."


for name, (blk, what) in S1.items():
  for variant in ("", "_thesis"):
    d = ROOT / name
    d.mkdir(parents=True, exist_ok=True)
    (d / "SystemStructure.ssd").write_text(ssd(name, f"S1 (thesis 4.2.1, 5.1): JR2-3R end-effector position tracking with {what}.",
                                               "s1_trajectory", blk, ["pickplace", "circle", "pickplace_thesis", "circle_thesis"], 30.0, 5.0))
    tuned = None if variant else S1_TUNED[name]
    note = _gain_note(tuned, f"tune_{name}") if tuned else " Thesis gains Ko = 20, Kc = 20, gamma = 1.2, Gamma = 3."
    ctrl = [("ctrl.robot", "jr2_3r"), ("ctrl.param_error", 0.1)] + (tuned or S1_GAINS[name])
    (d / f"pickplace{variant}.ssv").write_text(ssv(f"pickplace{variant}",
        "S1 task A: pick-and-place path with an unknown 2 kg payload (picked after the descent, dropped after the "
        "upward ramp), +10 % nominal-model error, friction, sensor noise and the eq. 5.2 disturbance (A = 5 N, wd = 0.5 rad/s). "
        "traj.home = the plant's initial EE pose." + note,
        [("traj.path", "pickplace"), ("traj.home", HOME), ("traj.payload_mass", 2.0),
         ("traj.dist_amp", 5.0), ("traj.dist_omega", 0.5)] + ctrl + common_plant(1.0, 1e-4)))
    (d / f"circle{variant}.ssv").write_text(ssv(f"circle{variant}",
        "S1 task B (sensitivity): eq. 5.1 circle mu = c + 0.3 [sin wt, -cos wt, sin wt], w = 0.5 rad/s, centre "
        "[0.6, 0.3, 0.75] m (eq. 5.1 has z_c = 0.95: on our JR2-3R its top, 1.25 m, is the arm's full stretch, "
        "so z_c is lowered by 0.2 m); 1 kg payload carried all along, +10 % model error, friction, noise, "
        "eq. 5.2 disturbance A = 5 N, wd = 1 rad/s. Approach 3 s + lap 14.6 s + return 3 s, then hold at home." + note,
        [("traj.path", "circle"), ("traj.home", HOME), ("traj.center", [0.6, 0.3, 0.75]), ("traj.radius", 0.3),
         ("traj.omega", 0.5), ("traj.laps", 1.0), ("traj.ramp_time", 2.0), ("traj.approach_time", 3.0),
         ("traj.payload_mass", 1.0), ("traj.payload_t_on", 0.0),
         ("traj.dist_amp", 5.0), ("traj.dist_omega", 1.0)] + ctrl + common_plant(1.0, 1e-4)))

#: S1 with an embedded controller's actuators (docs/results.md, "Actuators"): only plant.act_* values,
#: so `--ssv realistic_actuators` runs the default set (pickplace) with them and a test merges
#: them into another set's run
S1_ACTUATORS = [("plant.act_sample_time", 0.02), ("plant.act_delay_samples", 1), ("plant.act_torque_lag", 0.002),
                ("plant.act_speed_derating", True), ("plant.act_joint_limits", True),
                ("plant.act_encoder_cpr", 16384)]
for name in S1:
    (ROOT / name / "realistic_actuators.ssv").write_text(ssv("realistic_actuators",
        "Realistic actuators for S1 (JR2-3R, torque mode): the control law on an embedded loop of 20 ms "
        "(zero-order hold; an Arduino-class board computing the dynamics, as the thesis' prototype) with a "
        "one-sample computation delay, a 2 ms first-order torque lag (current loop, motor inductance), the "
        "DC-motor torque-speed line, the joint position limits (+-175 deg) and 14-bit joint encoders "
        "(16384 counts per output revolution, rates by differencing). Only plant.act_* values: merge them "
        "into a run of another set (tests/test_s1.py does for the circle).", S1_ACTUATORS))

for name, (blk, what) in S2.items():
  for variant in ("", "_k3"):
    d = ROOT / name
    d.mkdir(parents=True, exist_ok=True)
    (d / "SystemStructure.ssd").write_text(ssd(name, f"S2 (thesis 4.2.2, 5.2): JR2-3R end-effector tracking of the eight-shaped path with {what}.",
                                               "s2_trajectory", blk, ["ideal", "uncertain", "ideal_k3", "uncertain_k3"], 32.0, 0.0))
    k3 = [("ctrl.K1", 3.0), ("ctrl.K2", 3.0)] + ([("ctrl.K3", 3.0)] if "adaptive" in name else [])
    tuned = None if variant else S2_TUNED[name]
    ctrl = [("ctrl.robot", "jr2_3r"), ("ctrl.param_error", 0.1)] + (tuned or k3)
    gains = (_gain_note(tuned, f"tune_{name}") if tuned else
             " K1 = K2 = K3 = 3 I (Table 5.1).")
    traj = [("traj.path", "eight"), ("traj.home", HOME), ("traj.size", [0.5, 0.4, 0.1]), ("traj.duration", 30.0),
            ("traj.t_start", 1.0)]
    (d / f"ideal{variant}.ssv").write_text(ssv(f"ideal{variant}",
        "S2 ideal condition (Table 5.3): no disturbance, no friction, no noise, no payload; +10 % nominal-model error." + gains,
        traj + [("traj.payload_mass", 0.0)] + ctrl + common_plant(0.0, 0.0)))
    (d / f"uncertain{variant}.ssv").write_text(ssv(f"uncertain{variant}",
        "S2 uncertain condition (Table 5.3): +10 % model error, joint/wheel friction, sensor noise (sigma 1e-3, seed 1), "
        "payload changing along the path (2 kg picked at t = 8 s, dropped at t = 24 s)." + gains,
        traj + [("traj.payload_mass", 2.0), ("traj.payload_t_on", 8.0), ("traj.payload_t_off", 24.0)]
        + ctrl + common_plant(1.0, 1e-3)))
print("ok")

# -- S2 on the thesis prototype (Table 5.3's real-time row, issue 16) -----------------------
# ssp/s2_*_prototype: the same wiring with the Exudyn prototype plant (Table 5.2), the
# microcontroller's h = 10 ms, the controller's nominal model switched to the prototype and
# the eight centred on the prototype's EE home; drives rated 2 N m (hil/prototype_emulated.toml)
# and 6 rad/s joint speed (its robot description). Gains tuned on this plant
# (ssp/sweeps/tune_<system>_prototype.toml), one set per law for both conditions.
def _proto_home():
    from plant_models.prototype import PrototypePlant

    b = PrototypePlant()
    b.initialize(0.0)
    return [round(float(x), 9) for x in b.y["ee_pose"]], [float(x) for x in b.p["eta0"]]


PROTO_HOME, PROTO_ETA0 = _proto_home()
PROTO_DRIVE_TORQUE = 2.0  # N m, the emulated drives' rating (wheels and joints)
PROTO_PAYLOAD = 0.2  # kg, the prototype arm's payload_max (the JR2-3R sets carry 2 kg)
PROTO_METRICS = '''
          <mm:Metric name="peak_joint_speed" kind="peak_abs_elements" signal="plant.xi" first="4" last="6"/>'''
# ITAE sum on the ideal prototype condition (32 s, h = 10 ms), start (K = 3) -> best, runs
S2_PROTO_TUNED = {
    # 49.20 -> 0.6787, 110 runs (both gains near the 30 1/s bound)
    "s2_backstepping": [("ctrl.K1", 29.655846681613163), ("ctrl.K2", 29.217954074516058)],
    # 20.89 -> 0.007342, 132 runs
    "s2_adaptive_backstepping": [("ctrl.K1", 23.26053296595456), ("ctrl.K2", 28.525610339755275),
                                 ("ctrl.K3", 23.629409234416734)]}

for name, (blk, what) in S2.items():
  for variant in ("", "_k3"):
    d = ROOT / f"{name}_prototype"
    d.mkdir(parents=True, exist_ok=True)
    (d / "SystemStructure.ssd").write_text(ssd(
        f"{name}_prototype", f"S2 on the thesis prototype (Table 5.2; Table 5.3's real-time row): EE tracking of the eight with {what}, "
        "h = 10 ms (the microcontroller's 100 Hz). Written by ssp/s1_s2_generate.py.",
        "s2_trajectory", blk, ["ideal", "uncertain", "ideal_k3", "uncertain_k3"], 32.0, 0.0,
        plant_block="prototype_plant", step=0.01, extra_metrics=PROTO_METRICS))
    tuned = None if variant else S2_PROTO_TUNED[name]
    k3 = [("ctrl.K1", 3.0), ("ctrl.K2", 3.0)] + ([("ctrl.K3", 3.0)] if "adaptive" in name else [])
    gains = (_gain_note(tuned, f"tune_{name}_prototype") if tuned else " K1 = K2 = K3 = 3 I (Table 5.1).")
    ctrl = [("ctrl.robot", "prototype"), ("ctrl.param_error", 0.1), ("ctrl.tau_wheel_max", PROTO_DRIVE_TORQUE)] + (tuned or k3)
    obs = ""
    if "adaptive" in name:
        # the observer's M_hat^-1 e2 term diverges sampled at 10 ms on this light arm (for any
        # K3 >= 0.001): the plain observer (fmus/mmfmu_adaptive_backstepping_controller.py)
        ctrl.append(("ctrl.observer_coupling", False))
        obs = " Plain disturbance observer (ctrl.observer_coupling = false: see the controller FMU's docstring)."
    traj = [("traj.path", "eight"), ("traj.home", PROTO_HOME), ("traj.size", [0.5, 0.4, 0.1]), ("traj.duration", 30.0),
            ("traj.t_start", 1.0)]

    def plant(friction, noise):
        return [("plant.actuator_mode", "torque"), ("plant.friction_factor", friction), ("plant.noise_sigma", noise),
                ("plant.noise_seed", 1), ("plant.eta0", PROTO_ETA0), ("plant.wheel_torque_max", PROTO_DRIVE_TORQUE)]

    drives = (" Drives: 2 N m wheel and joint torque (ctrl.tau_wheel_max, plant.wheel_torque_max; joints: the robot's "
              "effort), 6 rad/s joint speed (the master's overspeed supervision trips 10 % above).") + obs
    (d / f"ideal{variant}.ssv").write_text(ssv(f"ideal{variant}",
        "S2 on the prototype, ideal condition (Table 5.3 real-time row; hil/prototype_emulated.toml runs it): no "
        "disturbance, friction, noise or payload; +10 % nominal-model error; traj.home = the prototype's EE home." + drives + gains,
        traj + [("traj.payload_mass", 0.0)] + ctrl + plant(0.0, 0.0)))
    (d / f"uncertain{variant}.ssv").write_text(ssv(f"uncertain{variant}",
        "S2 on the prototype, uncertain condition: +10 % model error, joint/wheel friction, sensor noise (sigma 1e-3, "
        f"seed 1), a {PROTO_PAYLOAD:g} kg payload (the arm's rated payload) picked at t = 8 s, dropped at t = 24 s." + drives + gains,
        traj + [("traj.payload_mass", PROTO_PAYLOAD), ("traj.payload_t_on", 8.0), ("traj.payload_t_off", 24.0)]
        + ctrl + plant(1.0, 1e-3)))
print("ok (prototype)")
