"""The fault-injector block: sits between controller and plant (and plant and controller).

Every ``<port>_in`` input is passed to output ``<port>`` with the scenario's faults applied;
``label_<port>`` outputs tell which faults are active per channel (bit mask, bits in
:data:`mm_cosim.faults.scenario.LABEL_BIT`: dead 1, stuck 2, loss 4, bias 8, noise 16,
delay 32, dropout 64, payload_step 128, wrench 256), so the results hold the ground truth.
``health[1..4]`` is the actuator health of the wheels (0 dead/stuck, k loss, 1 healthy).

Timing: ``do_step(t, h)`` maps the inputs at ``t`` to outputs valid at ``t + h`` and evaluates
the faults at ``t + h``, the time from which the plant uses them: a fault with ``start = 20``
acts on the plant from t = 20 s. Under Jacobi the injector adds one communication step of
latency to each path it sits on (as every block does).
"""
from __future__ import annotations


from ..blocks import WRENCH_UNITS, Block, Param, Port, config_units, rate_units
from ..errors import ConfigError
from .engine import FaultEngine
from .scenario import Scenario, load_scenario

#: port -> (size, unit, description); input ``<port>_in``, output ``<port>``
CHANNELS = {
    "wheel_cmd": (4, "rad/s", "wheel command FL, FR, RL, RR"),
    "joint_cmd": (6, "1", "arm joint command (rad/s or N.m, as the plant's actuator_mode)"),
    "eta_meas": (9, config_units(9), "measured configuration [x m, y m, psi rad, q rad...]"),
    "xi_meas": (9, rate_units(9), "measured body twist [u m/s, v m/s, r rad/s, dq rad/s...]"),
    "wheel_speed_meas": (4, "rad/s", "measured wheel speed FL, FR, RL, RR"),
    "payload_mass": (1, "kg", "payload mass"),
    "wrench": (6, WRENCH_UNITS, "external wrench on the end effector [N N N N.m N.m N.m]"),
}


def _ports():
    def unit(u):  # one unit, or one per element
        return {"unit": u} if isinstance(u, str) else {"units": tuple(u)}

    ins = tuple(Port(f"{p}_in", n, description=f"clean {d}", **unit(u)) for p, (n, u, d) in CHANNELS.items())
    outs = tuple(Port(p, n, description=f"faulty {d}", **unit(u)) for p, (n, u, d) in CHANNELS.items())
    labels = tuple(Port(f"label_{p}", n, "1", f"active-fault bit mask per channel of {p}")
                   for p, (n, u, d) in CHANNELS.items())
    extra = (Port("health", 4, "1", "wheel actuator health (0 failed .. 1 healthy), ground truth"),
             Port("n_active", 1, "1", "number of active faults"),
             Port("seed_used", 1, "1", "seed of the fault noise generators (recorded)"))
    return ins, outs + labels + extra


class FaultInjector(Block):
    """Fault injector: actuator, sensor, payload and disturbance faults from a scenario.

    Parameters: ``scenario`` is a file path (.toml/.yaml/.json) or inline JSON/TOML text
    (see :mod:`mm_cosim.faults.scenario`); ``seed`` >= 0 overrides the scenario's seed
    (-1: the scenario's, or 0 if it has none). Signals in ``when`` conditions name the
    injector's inputs, e.g. ``eta_meas_in[1] > 2``.
    """

    DEFAULT_EXPERIMENT = (0.0, 40.0, 0.01)  # the S5 runs: 40 s circle, 10 ms steps

    INPUTS, OUTPUTS = _ports()
    PARAMETERS = (Param("scenario", "", "1", "fault scenario: file path or inline JSON/TOML"),
                  Param("seed", -1, "1", "noise seed (-1: from the scenario, else 0)"))

    def __init__(self, *, scenario_obj: Scenario | None = None, **params):
        super().__init__(**params)
        self._scenario_obj = scenario_obj

    def _load(self) -> Scenario:
        if self._scenario_obj is not None:
            return self._scenario_obj
        s = str(self.p["scenario"]).strip()
        if not s:
            return Scenario()
        known = {p: n for p, (n, _u, _d) in CHANNELS.items()}
        return load_scenario(s, known_targets=known)

    def initialize(self, t0: float) -> None:
        sc = self._load()
        seed = int(self.p["seed"])
        for f in sc.faults:
            if f.when is not None:
                base = f.when.signal.split("[")[0]
                if base not in self.u:
                    raise ConfigError(f"condition signal '{f.when.signal}' is not an injector input; valid: "
                                      f"{', '.join(self.u)}", source=sc.source, element="when")
        self.engine = FaultEngine(sc, {p: n for p, (n, _u, _d) in CHANNELS.items()},
                                  seed=None if seed < 0 else seed)
        self.scenario_dict = sc.to_dict()
        self._apply(t0)

    def _signal(self, name: str) -> float:
        base, _, idx = name.partition("[")
        return float(self.u[base][int(idx[:-1]) - 1 if idx else 0])

    def _apply(self, t: float) -> None:
        clean = {p: self.u[f"{p}_in"] for p in CHANNELS}
        out, labels, health = self.engine.apply(t, clean, self._signal)
        for p in CHANNELS:
            self.y[p][:] = out[p]
            self.y[f"label_{p}"][:] = labels[p]
        self.y["health"][:] = health["wheel_cmd"]
        self.y["n_active"][0] = sum(1 for s in self.engine.states
                                    if s.started_at is not None and (s.f.end is None or t < s.f.end - 1e-9))
        self.y["seed_used"][0] = self.engine.seed

    def do_step(self, t: float, h: float) -> None:
        self._apply(t + h)

    # the engine holds generators, deques and latches: pickle it into the JSON state
    def get_state(self):
        import base64
        import pickle

        st = super().get_state()
        st["__engine__"] = base64.b64encode(pickle.dumps(getattr(self, "engine", None))).decode()
        return st

    def set_state(self, state) -> None:
        import base64
        import pickle

        state = dict(state)
        eng = state.pop("__engine__", None)
        super().set_state(state)
        if eng is not None:
            self.engine = pickle.loads(base64.b64decode(eng))
