"""Controller, trajectory and fault-injector ports declare their units where the quantity
is known (so controller-plant wiring is unit-checked): no more all-"1" modelDescriptions."""
from __future__ import annotations

import pytest

from mm_cosim.control.double_loop import DoubleLoopController
from mm_cosim.control.dynctrl import DynamicControllerBlock
from mm_cosim.control.ftc import FTCController, FTCTrajectory
from mm_cosim.control.jplus import JPlusController
from mm_cosim.control.resolved_motion import ResolvedMotionController
from mm_cosim.faults.injector import FaultInjector
from mm_cosim.trajectories.s1s2 import S1S2Trajectory
from mm_cosim.trajectories.shapes import ShapeTrajectory

#: ports whose quantity is mixed or dimensionless on purpose
DIMENSIONLESS = {"e1_norm", "health_in", "health", "mode", "n_active", "seed_used", "joint_cmd",
                 "joint_cmd_in", "joint_cmd_out"}


@pytest.mark.parametrize("block", [DoubleLoopController, DynamicControllerBlock, FTCController, FTCTrajectory,
                                   JPlusController, ResolvedMotionController, FaultInjector,
                                   S1S2Trajectory, ShapeTrajectory])
def test_ports_have_units(block):
    for p in block.INPUTS + block.OUTPUTS:
        if p.name in DIMENSIONLESS or p.name.startswith("label_"):
            continue
        assert "1" not in p.element_units(), (block.__name__, p.name, p.element_units())


def test_pose_and_configuration_units():
    pose = {p.name: p.element_units() for p in ShapeTrajectory.OUTPUTS}
    assert pose["pose_d"] == ["m", "m", "m", "rad", "rad", "rad"]
    assert pose["vel_d"][:3] == ["m/s"] * 3 and pose["acc_d"][3:] == ["rad/s2"] * 3
    ins = {p.name: p.element_units() for p in ResolvedMotionController.INPUTS}
    assert ins["eta"] == ["m", "m"] + ["rad"] * 7


def test_a_wrong_wiring_is_now_refused(tmp_path):
    """A trajectory velocity wired into a pose input: m/s into m is not convertible."""
    from mm_cosim.cosim.units import UnitError, conversion

    vel = {p.name: p.element_units() for p in ShapeTrajectory.OUTPUTS}["vel_d"]
    pose = {p.name: p.element_units() for p in ResolvedMotionController.INPUTS}["pose_d"]
    with pytest.raises(UnitError):
        conversion(vel[0], pose[0])
