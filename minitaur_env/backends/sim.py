"""PyBullet backend: the Minitaur of ``pybullet_data`` with its four-bar knees and a DC motor model.

Each control period holds the motor targets for ``substeps`` physics steps; at every physics step the
motor model turns the PD law into a torque, as the robot's motor drivers do between commands.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pybullet
import pybullet_data
from pybullet_utils import bullet_client

from minitaur_env._validation import integer, non_negative, positive
from minitaur_env.backends.base import MotorLimits, Outline, RobotBackend, RobotState
from minitaur_env.robot import CONTROL_PERIOD_S, LEG_NAMES, MOTOR_DIRECTIONS, MOTOR_NAMES, NUM_MOTORS, STANDING_MOTOR_ANGLE
from minitaur_env.terrain import Terrain, build_terrain

URDF = "quadruped/minitaur.urdf"
# Four-bar closure of each leg (from pybullet_envs' Minitaur): the two lower links meet at the foot.
KNEE_CONSTRAINT_POINT_R = (0.0, 0.005, 0.2)
KNEE_CONSTRAINT_POINT_L = (0.0, 0.01, 0.2)
STANDING_KNEE_ANGLE = -2.1834
SPAWN_HEIGHT = 0.2


class MotorModel:
    """A direct-drive DC motor under PD position control (the model of ``pybullet_envs``' ``motor.py``).

    The PD law gives a PWM duty cycle, ``pwm = kp (q_target - q) - kd dq``, clipped to [-1, 1]; the motor's
    current follows from the supply voltage and the back-EMF, and the torque from a measured
    current-torque curve that saturates (the torque limit).

    :param kp: proportional gain (duty cycle per rad); the paper's robot used 0.5
    :param kd: derivative gain (duty cycle per rad/s); the paper's robot used 0.005
    :param voltage: supply voltage (V)
    :param resistance: winding resistance (Ohm)
    :param torque_constant: torque constant (N m / A), also the back-EMF constant (V s / rad)
    :param max_torque: torque limit (N m)
    """

    # Measured current-torque curve of the Minitaur's motors (pybullet_envs).
    CURRENT_TABLE = np.array([0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0])
    TORQUE_TABLE = np.array([0.0, 1.0, 1.9, 2.45, 3.0, 3.25, 3.5])

    def __init__(
        self,
        kp: float = 0.5,
        kd: float = 0.005,
        voltage: float = 16.0,
        resistance: float = 0.186,
        torque_constant: float = 0.0954,
        max_torque: float = 3.5,
    ) -> None:
        # Finite: an infinite gain times a zero error is NaN, and NaN torques make NaN physics and rewards.
        self.kp, self.kd = positive("kp", kp), non_negative("kd", kd)
        self._volts_per_duty = positive("voltage", voltage)
        self._resistance = positive("resistance", resistance)
        self._torque_constant = positive("torque_constant", torque_constant)
        self._torque_table = np.minimum(self.TORQUE_TABLE, positive("max_torque", max_torque))

    def torque(self, targets: np.ndarray, angles: np.ndarray, velocities: np.ndarray) -> np.ndarray:
        """Motor torques (N m) for the targets, angles and velocities, all in motor-angle convention."""
        pwm = np.clip(self.kp * (targets - angles) - self.kd * velocities, -1.0, 1.0)
        current = (pwm * self._volts_per_duty - self._torque_constant * velocities) / self._resistance
        return np.sign(current) * np.interp(np.abs(current), self.CURRENT_TABLE, self._torque_table)


#: The camera's near plane (m): ground points closer to it, or behind it, are not drawn.
CAMERA_NEAR_M = 0.05


def draw_outlines(
    frame: np.ndarray,
    view: Sequence[float],
    projection: Sequence[float],
    outlines: Sequence[Outline],
    depth: np.ndarray | None = None,
    spacing_m: float = 0.01,
) -> None:
    """Draw closed polygons on the ground (their corners' (x, y), m) into ``frame`` in place, 2 pixels wide, as
    PyBullet's camera (``view``, ``projection``: its column-major 4x4 matrices) sees them; with the camera's
    ``depth`` buffer, not where something (the robot) stands in front of them."""
    height, width = frame.shape[:2]
    camera = np.asarray(projection, dtype=float).reshape(4, 4).T @ np.asarray(view, dtype=float).reshape(4, 4).T
    for corners, colour in outlines:
        corners = np.asarray(corners, dtype=float)
        edges = []
        for start, end in zip(corners, np.roll(corners, -1, axis=0)):
            count = max(2, int(np.linalg.norm(end - start) / spacing_m))
            edges.append(start + np.linspace(0.0, 1.0, count)[:, None] * (end - start))
        ground = np.concatenate(edges)
        clip = np.c_[ground, np.full(len(ground), 0.005), np.ones(len(ground))] @ camera.T  # 5 mm above the floor
        clip = clip[clip[:, 3] > CAMERA_NEAR_M]  # in front of the camera
        u = np.floor((clip[:, 0] / clip[:, 3] + 1.0) / 2.0 * width).astype(int)
        v = np.floor((1.0 - clip[:, 1] / clip[:, 3]) / 2.0 * height).astype(int)
        z = (clip[:, 2] / clip[:, 3] + 1.0) / 2.0  # the depth buffer's scale
        for du in (0, 1):
            for dv in (0, 1):
                inside = (u + du >= 0) & (u + du < width) & (v + dv >= 0) & (v + dv < height)
                if depth is not None:
                    inside[inside] &= z[inside] <= depth[v[inside] + dv, u[inside] + du] + 1e-3
                frame[v[inside] + dv, u[inside] + du] = colour


def connect_quietly() -> bullet_client.BulletClient:
    """A DIRECT PyBullet client, without the ``argv[0]=`` line that PyBullet's C code writes to stdout at every
    connection (file descriptor 1, which ``sys.stdout`` redirections do not reach, so it is silenced there)."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no stdout at all: nothing to silence
        return bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
    try:
        with open(os.devnull, "wb") as devnull:
            os.dup2(devnull.fileno(), 1)
            return bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
    finally:
        os.dup2(saved, 1)
        os.close(saved)


class PyBulletBackend(RobotBackend):
    """The simulated Minitaur (PyBullet, DIRECT mode: no screen needed).

    Position and yaw are ground truth from the simulator, standing in for motion capture.

    :param terrain: the ground surface
    :param terrain_center: centre of the area the terrain must cover (m)
    :param terrain_extent: size of that area along x and y (m)
    :param substeps: physics steps per control period
    :param motor_model: the motors' PD law and torque model
    :param motor_limits: accepted range of motor targets
    :param manual_reset_time_s: time charged for a person putting the robot back (s); the sim does it instantly
    :param control_period_s: length of one control step (s)
    """

    def __init__(
        self,
        terrain: Terrain,
        terrain_center: tuple[float, float] = (0.0, 0.0),
        terrain_extent: tuple[float, float] = (8.0, 5.0),
        substeps: int = 10,
        motor_model: MotorModel | None = None,
        motor_limits: MotorLimits | None = None,
        manual_reset_time_s: float = 30.0,
        control_period_s: float = CONTROL_PERIOD_S,
    ) -> None:
        super().__init__(control_period_s, motor_limits or MotorLimits())
        self.substeps = integer("substeps", substeps)  # not True, which Python counts as 1
        self.manual_reset_time_s = non_negative("manual_reset_time_s", manual_reset_time_s)
        self.terrain = terrain
        self.motor_model = motor_model or MotorModel()
        self._time = 0.0
        self._external_force: np.ndarray | None = None

        self._client = connect_quietly()
        self._client.setAdditionalSearchPath(pybullet_data.getDataPath())
        self._client.setGravity(0.0, 0.0, -9.8)
        # deterministicOverlappingPairs: contact pairs in a fixed order, so that a world restored from a saved state
        # (restore_state, a resumed run) steps exactly as the one that saved it did; without it they diverge at once.
        self._client.setPhysicsEngineParameter(
            fixedTimeStep=self.control_period_s / substeps, numSolverIterations=50, deterministicOverlappingPairs=1
        )
        self.ground_ids = build_terrain(self._client, terrain, terrain_center, terrain_extent)
        self.robot_id = self._client.loadURDF(URDF, [terrain_center[0], terrain_center[1], SPAWN_HEIGHT])
        joints = {
            self._client.getJointInfo(self.robot_id, j)[1].decode(): j for j in range(self._client.getNumJoints(self.robot_id))
        }
        self._motor_ids = [joints[name] for name in MOTOR_NAMES]
        knees = [joints[f"knee_{leg}{side}_link"] for leg in LEG_NAMES for side in ("L", "R")]
        self._knee_ids = knees
        for leg in range(len(LEG_NAMES)):
            self._client.createConstraint(
                self.robot_id,
                knees[2 * leg + 1],
                self.robot_id,
                knees[2 * leg],
                pybullet.JOINT_POINT2POINT,
                [0, 0, 0],
                KNEE_CONSTRAINT_POINT_R,
                KNEE_CONSTRAINT_POINT_L,
            )
        # Switch off PyBullet's default velocity motors: the motor model applies torques, and the knees are passive.
        self._client.setJointMotorControlArray(
            self.robot_id, self._motor_ids + knees, pybullet.VELOCITY_CONTROL, forces=[0.0] * (2 * NUM_MOTORS)
        )
        self._place(terrain_center, 0.0)

    # --- The backend interface -------------------------------------------------------------------------------------

    def _send_motor_targets(self, targets: np.ndarray) -> None:
        pass  # held in ``self._motor_targets`` by the base class and applied at every substep

    def advance(self) -> RobotState:
        targets = self._motor_targets
        for _ in range(self.substeps):
            if targets is not None:
                angles, velocities = self._motor_readings()
                torques = self.motor_model.torque(targets, angles, velocities) * MOTOR_DIRECTIONS
                self._client.setJointMotorControlArray(self.robot_id, self._motor_ids, pybullet.TORQUE_CONTROL, forces=torques)
            if self._external_force is not None:
                self._client.applyExternalForce(self.robot_id, -1, self._external_force, [0, 0, 0], pybullet.LINK_FRAME)
            self._client.stepSimulation()
        self._external_force = None
        self._time += self.control_period_s
        return self.read_state()

    def read_state(self) -> RobotState:
        angles, velocities = self._motor_readings()
        position, orientation = self._client.getBasePositionAndOrientation(self.robot_id)
        roll, pitch, yaw = self._client.getEulerFromQuaternion(orientation)
        _, angular_velocity_world = self._client.getBaseVelocity(self.robot_id)
        # A gyro measures the angular velocity in the torso's frame.
        rotation = np.asarray(self._client.getMatrixFromQuaternion(orientation)).reshape(3, 3)
        angular_velocity = rotation.T @ np.asarray(angular_velocity_world)
        return RobotState(
            time=self._time,
            motor_angles=angles,
            motor_velocities=velocities,
            roll=roll,
            pitch=pitch,
            roll_rate=float(angular_velocity[0]),
            pitch_rate=float(angular_velocity[1]),
            position=np.asarray(position),
            yaw=yaw,
        )

    def manual_reset(self, position: tuple[float, float], yaw: float) -> float:
        self._place(position, yaw)
        return self.manual_reset_time_s

    #: Files of :meth:`save_state`: PyBullet's own snapshot of the world, and the backend's clock and held command.
    STATE_FILES = ("robot.bullet", "robot.json")

    def save_state(self, folder: Path) -> bool:
        """Write the world (every body's pose, velocities and joint states, PyBullet's ``saveBullet``), the clock and
        the held motor targets into ``folder``. A backend built with the same arguments steps on from it exactly."""
        folder = Path(folder)
        self._client.saveBullet(str(folder / self.STATE_FILES[0]))
        targets = None if self._motor_targets is None else self._motor_targets.tolist()
        (folder / self.STATE_FILES[1]).write_text(json.dumps(dict(time=self._time, motor_targets=targets)))
        return True

    def restore_state(self, folder: Path) -> None:
        """Restore what :meth:`save_state` wrote; the world must have been built with the same terrain and workspace.

        :raises FileNotFoundError: if a state file is missing
        :raises ValueError: if PyBullet cannot read the snapshot or the clock file is damaged
        """
        folder = Path(folder)
        world, extra = (folder / name for name in self.STATE_FILES)
        for path in (world, extra):
            if not path.is_file():
                raise FileNotFoundError(f"{path} not found: no saved robot state")
        try:
            saved = json.loads(extra.read_text())
            motor_targets = saved["motor_targets"]
            clock = float(saved["time"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
            raise ValueError(f"{extra} is damaged: {error}") from None
        try:
            self._client.restoreState(fileName=str(world))
        except pybullet.error as error:
            raise ValueError(f"PyBullet cannot restore {world}: {error}") from None
        self._time = clock
        self._motor_targets = None if motor_targets is None else np.asarray(motor_targets, dtype=np.float64)
        self._external_force = None

    def render(self, width: int, height: int, outlines: Sequence[Outline] = ()) -> np.ndarray:
        target, _ = self._client.getBasePositionAndOrientation(self.robot_id)
        view = self._client.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=target, distance=1.2, yaw=30.0, pitch=-25.0, roll=0.0, upAxisIndex=2
        )
        projection = self._client.computeProjectionMatrixFOV(
            fov=60.0, aspect=width / height, nearVal=CAMERA_NEAR_M, farVal=20.0
        )
        _, _, rgba, depth, _ = self._client.getCameraImage(width, height, view, projection, renderer=pybullet.ER_TINY_RENDERER)
        frame = np.array(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]
        # Drawn into the image, not added to the world: the physics (and a saved state) stay as they are.
        draw_outlines(frame, view, projection, outlines, depth=np.asarray(depth, dtype=float).reshape(height, width))
        return frame

    def close(self) -> None:
        if self._client is not None:
            self._client.disconnect()
            self._client = None

    # --- Simulation-only tools (perturbations, test fixtures, benchmarks; the hardware has no such thing) ----------

    @property
    def bullet_client(self) -> bullet_client.BulletClient:
        """The PyBullet world (for benchmarks and debugging; the env never uses it)."""
        return self._client

    @property
    def motor_joint_ids(self) -> list[int]:
        """PyBullet joint indices of the 8 motors, in :data:`~minitaur_env.robot.MOTOR_NAMES` order."""
        return list(self._motor_ids)

    def push(self, force: tuple[float, float, float]) -> None:
        """Apply a force (N, in the torso's frame) to the torso during the next control period."""
        self._external_force = np.asarray(force, dtype=np.float64)

    def set_torso_pose(self, position: tuple[float, float], yaw: float) -> None:
        """Move the torso to ``position`` (x, y) facing ``yaw``, keeping its height, tilt and joint state."""
        current, orientation = self._client.getBasePositionAndOrientation(self.robot_id)
        roll, pitch, _ = self._client.getEulerFromQuaternion(orientation)
        self._client.resetBasePositionAndOrientation(
            self.robot_id, [position[0], position[1], current[2]], self._client.getQuaternionFromEuler([roll, pitch, yaw])
        )

    def foot_contact_heights(self) -> np.ndarray:
        """Heights (m) of the robot's current contact points with the ground."""
        points = [pt for ground in self.ground_ids for pt in self._client.getContactPoints(self.robot_id, ground)]
        return np.array([pt[5][2] for pt in points])  # the point on the robot: a foot sunk into soft ground is below 0

    def contact_points(self) -> int:
        """Number of contact points between the torso and the ground."""
        return sum(len(self._client.getContactPoints(self.robot_id, ground, linkIndexA=-1)) for ground in self.ground_ids)

    # --- Internals -------------------------------------------------------------------------------------------------

    def _motor_readings(self) -> tuple[np.ndarray, np.ndarray]:
        states = self._client.getJointStates(self.robot_id, self._motor_ids)
        angles = np.array([s[0] for s in states]) * MOTOR_DIRECTIONS
        velocities = np.array([s[1] for s in states]) * MOTOR_DIRECTIONS
        return angles, velocities

    def _place(self, position: tuple[float, float], yaw: float) -> None:
        """Put the robot upright, legs in the standing pose and at rest, above ``position``, then let it settle."""
        height = SPAWN_HEIGHT + self.terrain.surface_height
        self._client.resetBasePositionAndOrientation(
            self.robot_id, [position[0], position[1], height], self._client.getQuaternionFromEuler([0.0, 0.0, yaw])
        )
        self._client.resetBaseVelocity(self.robot_id, [0, 0, 0], [0, 0, 0])
        for motor, knee, direction in zip(self._motor_ids, self._knee_ids, MOTOR_DIRECTIONS):
            self._client.resetJointState(self.robot_id, motor, direction * STANDING_MOTOR_ANGLE, targetVelocity=0.0)
            self._client.resetJointState(self.robot_id, knee, direction * STANDING_KNEE_ANGLE, targetVelocity=0.0)
        self._motor_targets = np.full(NUM_MOTORS, STANDING_MOTOR_ANGLE)
        for _ in range(int(round(1.0 / self.control_period_s))):
            self.advance()
