"""URArm's command building and stop behaviour against stubs of the ur_rtde interfaces."""

from __future__ import annotations

import sys
import threading

import numpy as np
import pytest

from prospect_flow.drivers import protocols
from prospect_flow.drivers._common import MissingSDKError
from prospect_flow.drivers.ur import ArmStoppedError, URArm, URConfig
from prospect_flow.errors import ConfigError, DriverError, KinematicsError, UnreachablePoseError
from prospect_flow.kinematics.rotations import euler_zyx_to_matrix, rotvec_to_matrix


class StubControl:
    """rtde_control.RTDEControlInterface, recording every call; a motion lasts ``polls`` progress polls."""

    def __init__(self, receive: StubReceive, polls: int = 3) -> None:
        self.receive = receive
        self.calls: list[tuple] = []
        self.polls = polls
        self.safe = True
        self.ik = True
        self.move_raises: Exception | None = None
        self.stop_raises: Exception | None = None
        self.endless = False
        self.protective_stop_at_poll: int | None = None
        self.moving = threading.Event()
        self._left = 0
        self._target: list[float] | None = None

    def moveL(self, pose, *args):  # noqa: N802
        if isinstance(pose[0], list):  # the path form: moveL(path, asynchronous)
            self.calls.append(("moveL path", [list(p) for p in pose], *args))
            pose = pose[-1][:6]
        else:
            self.calls.append(("moveL", list(pose), *args))
        if self.move_raises:
            raise self.move_raises
        self._left, self._target = self.polls, list(pose)
        self.moving.set()
        return True

    def getAsyncOperationProgress(self):  # noqa: N802
        if self.protective_stop_at_poll is not None:
            self.protective_stop_at_poll -= 1
            if self.protective_stop_at_poll == 0:
                self.receive.protective = True  # the controller stops the arm mid-motion
        if self.endless:
            return 1
        if self._left > 0:
            self._left -= 1
            return 1
        if self._target is not None:
            self.receive.pose = self._target
        return -1

    def stopL(self, a, asynchronous):  # noqa: N802
        self.calls.append(("stopL", a, asynchronous))
        if self.stop_raises:
            raise self.stop_raises
        self.endless = False
        self._left, self._target = 0, None

    def isPoseWithinSafetyLimits(self, pose):  # noqa: N802
        return self.safe

    def getInverseKinematicsHasSolution(self, x):  # noqa: N802
        return self.ik

    def setTcp(self, tcp_offset):  # noqa: N802
        self.calls.append(("setTcp", list(tcp_offset)))
        return True

    def triggerProtectiveStop(self):  # noqa: N802
        self.calls.append(("triggerProtectiveStop",))
        return True

    def stopScript(self):  # noqa: N802
        self.calls.append(("stopScript",))

    def disconnect(self):
        self.calls.append(("disconnect",))

    def names(self) -> list[str]:
        return [c[0] for c in self.calls]


class StubReceive:
    def __init__(self) -> None:
        self.pose = [0.3, -0.1, 0.4, 0.0, 0.0, 0.0]
        self.protective = False
        self.emergency = False
        self.disconnected = False

    def getActualTCPPose(self):  # noqa: N802
        return list(self.pose)

    def isProtectiveStopped(self):  # noqa: N802
        return self.protective

    def isEmergencyStopped(self):  # noqa: N802
        return self.emergency

    def disconnect(self):
        self.disconnected = True


@pytest.fixture
def rtde():
    receive = StubReceive()
    return StubControl(receive), receive


def make_arm(rtde, **settings) -> URArm:
    control, receive = rtde
    return URArm(URConfig("192.0.2.10", **{"poll_s": 0.001, **settings}), control=control, receive=receive)


def test_move_tool_builds_an_async_movel_with_the_configured_limits(rtde):
    control, receive = rtde
    with make_arm(rtde, speed_m_s=0.07, acceleration_m_s2=0.4) as arm:
        assert isinstance(arm, protocols.Arm)
        rotation = euler_zyx_to_matrix([0.3, -0.2, 0.1])
        arm.move_tool(np.array([0.25, 0.05, 0.3]), rotation)
        (name, pose, speed, acc, asynchronous), *_ = control.calls
        assert (name, speed, acc, asynchronous) == ("moveL", 0.07, 0.4, True)
        assert pose[:3] == [0.25, 0.05, 0.3]
        np.testing.assert_allclose(rotvec_to_matrix(np.array(pose[3:])), rotation, atol=1e-12)
        t, r = arm.tool_pose()
        np.testing.assert_allclose(t, [0.25, 0.05, 0.3])
        np.testing.assert_allclose(r, rotation, atol=1e-12)
    assert control.names()[-3:] == ["stopL", "stopScript", "disconnect"] and receive.disconnected


def test_unreachable_poses_move_nothing(rtde):
    control, _ = rtde
    arm = make_arm(rtde)
    control.safe = False
    with pytest.raises(UnreachablePoseError, match="outside the controller's safety limits"):
        arm.move_tool(np.zeros(3), np.eye(3))
    control.safe, control.ik = True, False
    with pytest.raises(UnreachablePoseError, match="no inverse kinematics solution"):
        arm.move_tool(np.zeros(3), np.eye(3))
    with pytest.raises(KinematicsError, match="3 finite numbers"):
        arm.move_tool(np.array([np.nan, 0, 0]), np.eye(3))
    with pytest.raises(KinematicsError):
        arm.move_tool(np.zeros(3), np.ones((3, 3)))
    assert "moveL" not in control.names()


def test_an_exception_during_a_motion_stops_the_arm(rtde):
    control, _ = rtde
    arm = make_arm(rtde, stop_deceleration_m_s2=2.5)
    control.move_raises = RuntimeError("RTDE control script is not running")
    with pytest.raises(DriverError, match="failed .*RTDE control script is not running.*the arm was stopped"):
        arm.move_tool(np.zeros(3), np.eye(3))
    assert control.calls[-1] == ("stopL", 2.5, False)


def test_a_protective_stop_during_a_motion_is_an_error(rtde):
    control, receive = rtde
    arm = make_arm(rtde)
    control.endless = True
    control.protective_stop_at_poll = 2
    with pytest.raises(ArmStoppedError, match="protective stop is active"):
        arm.move_tool(np.zeros(3), np.eye(3))
    assert control.names() == ["moveL", "stopL"]
    with pytest.raises(ArmStoppedError, match="protective stop is active"):
        arm.move_tool(np.zeros(3), np.eye(3))  # still stopped: refused before any command
    assert control.names() == ["moveL", "stopL"]


def test_stop_from_another_thread_ends_a_motion(rtde):
    control, _ = rtde
    arm = make_arm(rtde)
    control.endless = True
    errors: list[BaseException] = []

    def move():
        try:
            arm.move_tool(np.array([0.2, 0.0, 0.3]), np.eye(3))
        except BaseException as e:  # noqa: BLE001 - handed to the test thread
            errors.append(e)

    mover = threading.Thread(target=move)
    mover.start()
    assert control.moving.wait(2.0)
    arm.stop()
    mover.join(2.0)
    assert not mover.is_alive()
    assert isinstance(errors[0], ArmStoppedError) and "stopped on request" in str(errors[0])
    assert control.names().count("stopL") == 1


def test_stop_when_idle_and_a_failing_stopl(rtde):
    control, _ = rtde
    arm = make_arm(rtde)
    arm.stop()
    assert control.calls[-1] == ("stopL", 1.2, False)
    control.stop_raises = RuntimeError("not connected")
    with pytest.raises(DriverError, match="a protective stop was triggered instead"):
        arm.stop()
    assert control.calls[-1] == ("triggerProtectiveStop",)


def test_arrival_is_checked(rtde):
    control, receive = rtde
    arm = make_arm(rtde, position_tolerance_m=1e-3)
    control.getAsyncOperationProgress = lambda: -1  # ends at once, without moving
    with pytest.raises(DriverError, match=r"moveL ended .* mm"):
        arm.move_tool(np.array([0.0, 0.3, 0.3]), np.eye(3))


def test_tcp_offset_is_set(rtde):
    control, _ = rtde
    make_arm(rtde, tcp_offset=(0, 0, 0.05, 0, 0, 0))
    assert control.calls[0] == ("setTcp", [0.0, 0.0, 0.05, 0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    "options",
    [{"speed_m_s": 0.0}, {"speed_m_s": 5.0}, {"acceleration_m_s2": -1.0}, {"speed_m_s": float("nan")},
     {"tcp_offset": (0, 0, 1)}, {"poll_s": 0.0}],
)
def test_limits_are_validated(options):
    # The error names the field; a rig prefixes its section path, "arm.ur." (tests/test_rig_config.py).
    (name,) = options
    with pytest.raises(ConfigError, match=f"^{name}: (expected|must be positive)"):
        URConfig("host", **options)


def test_config_is_constructible_from_defaults():
    # host "": the rig requires one
    assert URConfig() == URConfig("", 0.05, 0.3, 1.2, None, 1e-3, 0.01, 0.008, 0.005, 60.0)


def test_missing_ur_rtde_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "rtde_control", None)
    monkeypatch.setitem(sys.modules, "rtde_receive", None)
    with pytest.raises(MissingSDKError, match=r"needs ur-rtde .*pip install prospect-flow\[hardware\]"):
        URArm(URConfig("192.0.2.10"))


def test_closed_arm_refuses_motion(rtde):
    arm = make_arm(rtde)
    arm.close()
    arm.close()
    with pytest.raises(DriverError, match="is closed"):
        arm.move_tool(np.zeros(3), np.eye(3))


def test_move_path_is_one_blended_movel_through_checked_poses(rtde):
    control, receive = rtde
    arm = make_arm(rtde, blend_m=0.01)
    r = np.eye(3)
    poses = [(np.array([0.3, 0.0, 0.30]), r), (np.array([0.3, 0.1, 0.30]), r), (np.array([0.3, 0.1, 0.20]), r)]
    arm.move_path(poses)
    (name, path, asynchronous), = [c for c in control.calls if c[0].startswith("moveL")]
    assert name == "moveL path" and asynchronous is True
    assert [p[:3] for p in path] == [[0.3, 0.0, 0.3], [0.3, 0.1, 0.3], [0.3, 0.1, 0.2]]
    assert [p[8] for p in path] == [0.01, 0.01, 0.0]  # blended through the via poses, stopping at the last
    assert np.allclose(receive.getActualTCPPose()[:3], [0.3, 0.1, 0.2])
    control.calls.clear()
    control.ik = False
    with pytest.raises(UnreachablePoseError):
        arm.move_path(poses)
    assert not [c for c in control.calls if c[0].startswith("moveL")]  # nothing moved
