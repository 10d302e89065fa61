"""Scene composition: table arena + robot (mount, arm, gripper) + task objects + camera -> MjModel.

A scene *model* depends on `(robot, task, variation)`; the seed only changes the initial state
(`Task.reset`), so one compiled model serves every seed of a variation.

Control. robosuite's arms have torque motors; we turn each arm motor into a joint position servo
(`ctrl` = target joint angle in rad, PD gains from the arm's inertia at home, force limits = the
motor's torque limits) and compensate gravity on the robot's bodies, so the arm tracks joint targets
sent at the control rate. Gripper actuators are robosuite's own position actuators.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import mujoco
import numpy as np

from pipelines.robots import RobotSpec, get_robot

TABLE_TOP_Z = 0.8  # m, height of the table surface
TABLE_SIZE = (0.9, 1.2, 0.05)  # m, full x, y, thickness
CAMERA_NAME = "djepa_cam"
ROBOT_PREFIXES = ("robot0_", "gripper0_", "mount0_", "fixed_mount0_")
HIDDEN_GROUP = 3  # geom group of robosuite's collision geoms (not rendered)
PHYSICS_DT = 0.002  # s
SERVO_HZ = 6.0  # natural frequency of the joint position servos
SERVO_DAMPING = 1.0  # damping ratio


@dataclass
class Scene:
    """A compiled scene and the indices a simulator needs.

    Index arrays refer to `model`: `arm_qpos`/`arm_dof` are qpos/dof addresses of the arm joints,
    `arm_act`/`grip_act` actuator ids, `tcp_site` the site id of the tool-centre point.
    """

    robot: RobotSpec
    task_name: str
    variation: int
    model: mujoco.MjModel
    arm_joints: np.ndarray
    arm_qpos: np.ndarray
    arm_dof: np.ndarray
    arm_act: np.ndarray
    grip_act: np.ndarray
    grip_qpos: np.ndarray
    grip_ctrl_open: np.ndarray
    grip_ctrl_closed: np.ndarray
    tcp_site: int
    camera: int
    home_qpos: np.ndarray
    robot_bodies: np.ndarray
    robot_geoms: np.ndarray
    gripper_geoms: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def arm_limits(self) -> np.ndarray:
        """Joint position limits of the arm (rad), shape (dof, 2)."""
        return self.model.jnt_range[self.arm_joints].copy()


def build_scene(robot: str | RobotSpec, task, variation: int = 0) -> Scene:
    """Compose and compile the scene of `task` (a `pipelines.tasks.base.Task`, e.g. from
    `pipelines.tasks.get_task(name)`; `pipelines.episode.SceneCache` takes names) for `robot`.

    A task name is refused: the tasks build on this module, so it does not look them up."""
    import warnings

    if isinstance(task, str):
        raise TypeError(f"build_scene takes a Task, not its name: pass pipelines.tasks.get_task({task!r})")
    spec = get_robot(robot) if isinstance(robot, str) else robot
    task.check_variation(variation)
    from pipelines.robots import _robosuite_models

    _robosuite_models(spec.model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from robosuite.models import MujocoWorldBase
        from robosuite.models.arenas import TableArena

    world = MujocoWorldBase()
    robot_model, gripper_model = spec.build()
    robot_model.set_base_xpos(spec.table_base(robot_model, TABLE_SIZE[0]))
    world.merge(robot_model)
    arena = TableArena(table_full_size=TABLE_SIZE, table_offset=(0, 0, TABLE_TOP_Z))
    world.merge(arena)
    hidden = _tag_robosuite_collision_geoms(world)
    if spec.gripper.startswith("Robotiq85"):
        _close_robotiq85_linkage(world.root, gripper_model.naming_prefix)
    _merge_snippet(world, task.mjcf(variation))
    ET.SubElement(world.worldbody, "camera", name=CAMERA_NAME, pos="1 0 1.5", quat="1 0 0 0", fovy="45")

    # Gravity compensation must be in the MJCF: MuJoCo only applies it to bodies flagged at compile time.
    for body in world.worldbody.iter("body"):
        if body.get("name", "").startswith(ROBOT_PREFIXES):
            body.set("gravcomp", "1")
    xml = world.get_xml()
    model = mujoco.MjModel.from_xml_string(xml)
    for g in hidden:
        model.geom_group[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g)] = HIDDEN_GROUP
    model.opt.timestep = PHYSICS_DT
    # No air. robosuite's world sets air density 1.2 / viscosity 2e-5, and MuJoCo's inertia-box fluid
    # model then sizes each body's "sail" from its mass and inertia: robosuite's placeholder bodies
    # (finger tips: 10 g with 0.01 kg m^2; Sawyer's l1_2/l2_2/l4_2 links) become 2.45 m boxes whose
    # drag reaches ~10 N m on the Sawyer's wrist at 1 rad/s, more than its 9 N m torque limit.
    model.opt.density = 0.0
    model.opt.viscosity = 0.0
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # Throughput: no multisampling; offscreen buffer large enough for re-renders up to 1024 px.
    model.vis.quality.offsamples = 0
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, 1024)
    model.vis.global_.offheight = max(model.vis.global_.offheight, 1024)

    name = lambda obj, i: mujoco.mj_id2name(model, obj, i) or ""  # noqa: E731
    arm_joint_names = list(robot_model.joints)
    arm_joints = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in arm_joint_names])
    if (arm_joints < 0).any():
        raise RuntimeError(f"arm joints not found in compiled model: {arm_joint_names}")
    joint_trn = model.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT
    arm_act = np.array(
        [i for i in range(model.nu) if joint_trn[i] and model.actuator_trnid[i, 0] in set(arm_joints.tolist())],
        dtype=int,
    )
    arm_act = arm_act[np.argsort([list(arm_joints).index(model.actuator_trnid[i, 0]) for i in arm_act])]
    grip_act = np.array([i for i in range(model.nu) if name(mujoco.mjtObj.mjOBJ_ACTUATOR, i).startswith("gripper0_")])
    grip_joints = sorted({j for i in grip_act for j in _actuated_joints(model, i)})

    robot_bodies = np.array(
        [b for b in range(model.nbody) if name(mujoco.mjtObj.mjOBJ_BODY, b).startswith(ROBOT_PREFIXES)]
    )
    robot_geoms = np.array([g for g in range(model.ngeom) if model.geom_bodyid[g] in set(robot_bodies.tolist())])
    gripper_geoms = np.array(
        [g for g in robot_geoms if name(mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[g]).startswith("gripper0_")]
    )

    # Gripper: actuator commands for open / closed, from robosuite's normalised pattern.
    opened, closed = spec.gripper_ctrl_pattern()
    lo, hi = model.actuator_ctrlrange[grip_act].T
    bias, weight = 0.5 * (hi + lo), 0.5 * (hi - lo)
    grip_ctrl_open, grip_ctrl_closed = bias + weight * opened, bias + weight * closed

    # No arm self-collisions (robosuite's Sawyer base touches its first link, blocking j0): arm and
    # mount geoms get contype 2 / conaffinity 1, so they still collide with every default geom.
    # Gripper geoms keep their own settings (linkage grippers rely on them).
    arm_geoms = np.setdiff1d(robot_geoms, gripper_geoms)
    colliding = arm_geoms[(model.geom_contype[arm_geoms] != 0) | (model.geom_conaffinity[arm_geoms] != 0)]
    model.geom_contype[colliding] = 2
    model.geom_conaffinity[colliding] = 1

    home = spec.home_qpos()
    _make_arm_servos(model, arm_joints, arm_act, robot_bodies, home)

    scene = Scene(
        robot=spec,
        task_name=task.name,
        variation=variation,
        model=model,
        arm_joints=arm_joints,
        arm_qpos=model.jnt_qposadr[arm_joints].copy(),
        arm_dof=model.jnt_dofadr[arm_joints].copy(),
        arm_act=arm_act,
        grip_act=grip_act,
        grip_qpos=model.jnt_qposadr[np.array(grip_joints, dtype=int)].copy(),
        grip_ctrl_open=grip_ctrl_open,
        grip_ctrl_closed=grip_ctrl_closed,
        tcp_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "gripper0_right_grip_site"),
        camera=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME),
        home_qpos=home,
        robot_bodies=robot_bodies,
        robot_geoms=robot_geoms,
        gripper_geoms=gripper_geoms,
    )
    if scene.tcp_site < 0:
        raise RuntimeError("gripper0_right_grip_site not found in the compiled model")
    base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "robot0_base")
    scene.info["base_body"], scene.info["base_pos"] = base, model.body_pos[base].copy()
    scene.info["grip_q_open"], scene.info["grip_q_closed"] = _calibrate_gripper(scene)
    return scene


def _actuated_joints(model: mujoco.MjModel, act: int) -> list[int]:
    """Joint ids an actuator drives: its joint, or the joints of its fixed tendon (XArm7's gripper
    drives a tendon over its two driver joints)."""
    trn = model.actuator_trnid[act, 0]
    if model.actuator_trntype[act] != mujoco.mjtTrn.mjTRN_TENDON:
        return [int(trn)]
    adr, num = model.tendon_adr[trn], model.tendon_num[trn]
    return [int(model.wrap_objid[w]) for w in range(adr, adr + num) if model.wrap_type[w] == mujoco.mjtWrap.mjWRAP_JOINT]


def set_base_offset(scene: Scene, offset_xy=(0.0, 0.0)) -> None:
    """Move the robot (mount, arm, gripper) by `offset_xy` m in the world's x-y plane from its
    default place at the table; (0, 0) restores the default. Edits the compiled model in place,
    so it applies to every `MjData` of the scene from its next forward pass."""
    base = scene.info["base_body"]
    scene.model.body_pos[base] = scene.info["base_pos"] + np.array([offset_xy[0], offset_xy[1], 0.0])
    scene.info["base_offset"] = (float(offset_xy[0]), float(offset_xy[1]))


def _calibrate_gripper(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Finger joint positions of the fully open and fully closed gripper (free air, arm at home)."""
    model = scene.model
    data = mujoco.MjData(model)
    result = []
    for ctrl in (scene.grip_ctrl_closed, scene.grip_ctrl_open):
        data.qpos[scene.arm_qpos] = scene.home_qpos
        data.ctrl[scene.arm_act] = scene.home_qpos
        data.ctrl[scene.grip_act] = ctrl
        mujoco.mj_step(model, data, nstep=int(2.0 / model.opt.timestep))  # Jaco needs ~1.3 s
        result.append(data.qpos[scene.grip_qpos].copy())
    closed, opened = result
    return opened, closed


def _tag_robosuite_collision_geoms(world) -> list[str]:
    """Names of robosuite's collision-only geoms (group 0), naming the unnamed ones.

    robosuite keeps collision geoms in group 0 and visuals in group 1, and computes inertia from
    group 0 only. After compiling we move these to HIDDEN_GROUP, so that task geoms can live in the
    default group 0 (visible, colliding and massive) while robosuite's collision meshes stay hidden.
    """
    names = []
    for k, geom in enumerate(world.worldbody.iter("geom")):
        if geom.get("group", "0") == "0":
            if not geom.get("name"):
                geom.set("name", f"rs_collision_{k}")
            names.append(geom.get("name"))
    return names


ROBOTIQ85_DRIVER_DAMPING = 2.0  # N m s/rad on the two driver joints: tau = kv / kp = 2 / 20 = 0.1 s
ROBOTIQ85_DRIVER_ARMATURE = 0.01  # kg m^2: keeps timestep * damping small against the driver's inertia


def _close_robotiq85_linkage(root: ET.Element, prefix: str) -> None:
    """Make robosuite 1.5's Robotiq 2F-85 a working parallel gripper (edits the MJCF before compiling).

    robosuite 1.5's model leaves both four-bar linkages open: the inner knuckle and the inner finger
    are separate chains, tied only by a soft fixed tendon (`*_12_cpl`, stiffness 0.4, limited to
    [-1, 1]) and there is no equality constraint and no contact exclusion. The pin where the inner
    knuckle meets the inner finger is modelled as two overlapping collision meshes (11.5 mm deep at
    qpos0), so the first contact impulse throws the fingers out of their joint ranges and they jam in
    self-collision. Fix, as in robosuite <= 1.4 and MuJoCo Menagerie's robotiq_2f85:
      * close each loop with a `connect` equality at the inner knuckle's distal pin (the linkage is a
        parallelogram: that pin is the outer knuckle -> inner finger offset, (0, 0.0376, 0.043), in the
        inner knuckle's frame; MuJoCo computes the inner-finger side from qpos0, where it holds);
      * exclude contacts inside each pin (inner knuckle <-> inner finger);
      * drop the two coupling tendons: with the loop closed their length is 5 q, so their limit would
        stop the gripper at q = 0.2 and their spring fight the actuator;
      * damp the driver joints: the fingers weigh ~50 g and kp = 20, so undamped they slam into the
        joint limits in ~15 ms and bounce; with the damping closing/opening is a first-order lag.
    """
    for tendons in root.iter("tendon"):
        for fixed in list(tendons):
            if fixed.get("name", "").startswith(prefix) and fixed.get("name", "").endswith("_12_cpl"):
                tendons.remove(fixed)
    equality = root.find("equality")
    if equality is None:
        equality = ET.SubElement(root, "equality")
    contact = root.find("contact")
    if contact is None:
        contact = ET.SubElement(root, "contact")
    for side in ("left", "right"):
        knuckle, finger = f"{prefix}{side}_inner_knuckle", f"{prefix}{side}_inner_finger"
        ET.SubElement(
            equality, "connect", name=f"{prefix}{side}_linkage", body1=knuckle, body2=finger,
            anchor="0 0.0376 0.043", solref="0.005 1", solimp="0.95 0.99 0.001",
        )
        ET.SubElement(contact, "exclude", body1=knuckle, body2=finger)
    drivers = {f"{prefix}finger_joint", f"{prefix}right_outer_knuckle_joint"}
    for joint in root.iter("joint"):
        if joint.get("name") in drivers:
            joint.set("damping", str(ROBOTIQ85_DRIVER_DAMPING))
            joint.set("armature", str(ROBOTIQ85_DRIVER_ARMATURE))


def _merge_snippet(world, snippet: str) -> None:
    """Merge a task's `<mujoco>` snippet (asset, worldbody, contact, equality, ...) into the world."""
    if not snippet:
        return
    root = ET.fromstring(snippet)
    for section in root:
        target = world.root.find(section.tag)
        if target is None:
            target = ET.SubElement(world.root, section.tag)
        for child in section:
            target.append(child)


def _make_arm_servos(model: mujoco.MjModel, arm_joints, arm_act, robot_bodies, home: np.ndarray) -> None:
    """Turn the arm's torque motors into PD position servos (gravity is compensated by the bodies'
    `gravcomp` flag, set in the MJCF)."""
    data = mujoco.MjData(model)
    data.qpos[model.jnt_qposadr[arm_joints]] = home
    mujoco.mj_forward(model, data)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, M, data.qM)
    dofs = model.jnt_dofadr[arm_joints]
    inertia = np.diag(M)[dofs] + model.dof_armature[dofs]
    omega = 2 * np.pi * SERVO_HZ
    kp = np.maximum(inertia * omega**2, 20.0)
    kv = 2 * SERVO_DAMPING * np.sqrt(kp * inertia)
    for i, a in enumerate(arm_act):
        torque_limit = model.actuator_ctrlrange[a] * model.actuator_gear[a, 0]
        j = arm_joints[i]
        model.actuator_gaintype[a] = mujoco.mjtGain.mjGAIN_FIXED
        model.actuator_gainprm[a, :3] = [kp[i], 0, 0]
        model.actuator_biastype[a] = mujoco.mjtBias.mjBIAS_AFFINE
        model.actuator_biasprm[a, :3] = [0, -kp[i], -kv[i]]
        model.actuator_gear[a, 0] = 1.0
        model.actuator_ctrlrange[a] = model.jnt_range[j] if model.jnt_limited[j] else (-4 * np.pi, 4 * np.pi)
        model.actuator_ctrllimited[a] = 1
        model.actuator_forcerange[a] = torque_limit
        model.actuator_forcelimited[a] = 1
