"""`BatchedWorld` on MuJoCo: N worlds stepped by `mujoco.rollout` on a persistent thread pool.

One control step is one rollout call of `decimation` physics steps over the whole batch, the
action held; the rollout threads release the GIL, so every core steps physics while Python only
assembles controls before and observations after.

The model may be a scene (the robot and objects on their own joints, `sim.scenes`): the robot's
coordinates are the prefixes of MuJoCo's qpos and qvel (robot_description.state_mapping), and
`qpos`, `qvel`, `state()`, `set_state` and the observation see only them. The objects' joints
live on in the full physics state (stepped, reset to the model's qpos0 at rest, snapshot with
the rest) and are read by name with `object_qpos`, `object_qvel` and `scene_sensor`.
"""

from __future__ import annotations

import copy
import os
import time
from functools import partial

import mujoco
import mujoco.rollout
import numpy as np

from wlm.robot_description import DEFAULT_SPEC, RobotSpec
from wlm.robot_description.loaders import load_mujoco, load_pinocchio
from wlm.robot_description.state_mapping import StateMapping, quat_wxyz_to_matrix

from .action import ActionMapper, check_action
from .arm_clearance import ArmClearance
from .config import SimConfig
from .layout import CMD_DIM, OBS_SLICES, TORQUE_JOINTS
from .observation import (CommandErrorIntegral, StateIndex, compute_observation, rotvec_of,
                          velocity_in_yaw_frame, world_to_arm_frame, yaw_of)
from .row_cache import RowCache
from .sensors import sensor_slice
from .wheel_slip import wheel_slip
from .world import BatchedWorld, Signals, WorldState

_STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
_DOFS = {int(mujoco.mjtJoint.mjJNT_FREE): 6, int(mujoco.mjtJoint.mjJNT_BALL): 3}  # else 1
_OBS_COMMANDS = slice(OBS_SLICES["cmd_vx"].start, OBS_SLICES["cmd_gripper_rotvec_yaw"].stop)


class MujocoWorld(BatchedWorld):
    def __init__(self, config: SimConfig | None = None, model: mujoco.MjModel | None = None,
                 spec: RobotSpec = DEFAULT_SPEC):
        self.cfg = config or SimConfig()
        self.spec = spec
        self.model = model if model is not None else load_mujoco()
        self.n_envs = self.cfg.n_envs
        dt = self.model.opt.timestep
        self.decimation = int(round(self.cfg.control_dt / dt))
        if self.decimation < 1 or abs(self.decimation * dt - self.cfg.control_dt) > 1e-9:
            raise ValueError(f"control_dt {self.cfg.control_dt} s is not a whole multiple of the "
                             f"physics step {dt} s")
        self.control_dt = self.decimation * dt
        self.n_threads = self.cfg.n_threads or os.cpu_count() or 1
        self._rollout = mujoco.rollout.Rollout(nthread=self.n_threads if self.n_threads > 1 else 0)
        self._datas = [mujoco.MjData(self.model) for _ in range(max(1, self.n_threads))]
        self._models = [self.model] * self.n_envs  # a world gets its own copy once varied
        self._own_model = np.zeros(self.n_envs, dtype=bool)
        self._const_stale: set[int] = set()  # worlds whose model awaits mj_setConst
        self._scratch = self._datas[0]
        self.mapping = StateMapping(self.model, load_pinocchio(spec=spec))
        self._index = StateIndex.from_model(self.model, spec)
        self._mapper = ActionMapper(spec, self.cfg.enforce_speed_limit)
        self._mount = np.array(spec.params.arm_mount_xyz)

        m = self.model
        self.nstate = mujoco.mj_stateSize(m, _STATE_SPEC)
        nq, nv = self.mapping.nq_mj, self.mapping.nv  # the robot's prefix of qpos and qvel
        self._qpos_slice = slice(1, 1 + nq)  # FULLPHYSICS: time, qpos, qvel, ...
        self._qvel_slice = slice(1 + m.nq, 1 + m.nq + nv)
        self._full_qpos_slice = slice(1, 1 + m.nq)
        self._object_q = slice(1 + nq, 1 + m.nq)  # the scene's object joints (empty: robot only)
        self._object_v = slice(1 + m.nq + nv, 1 + m.nq + m.nv)
        self.object_joints = self.mapping.object_joints
        self._torque_v = np.array([m.joint(n).dofadr[0] for n in TORQUE_JOINTS])
        self._act_torque = np.array([m.actuator(f"{n}_motor").id for n in TORQUE_JOINTS])
        self._act_arm = np.array([m.actuator(f"{n}_pd").id for n in spec.arm_joints])
        self._act_finger = np.array([m.actuator(f"{n}_pd").id for n in spec.gripper_joints])
        self._sens = {name: self._sensor_slice(name) for name in
                      ("gripper_pos", "gripper_quat", "base_com", "arm_com")}
        self._sens_arm_torque = [self._sensor_slice(f"{n}_torque") for n in spec.arm_joints]
        self._sens_contact = [self._sensor_slice(f"{n}_contact") for n in spec.arm_links]
        self._arm_clearance = ArmClearance(m, spec)
        self._sens_wheel = [tuple(self._sensor_slice(f"{n}_{k}") for k in ("linvel", "angvel", "axis"))
                            for n in spec.wheel_links]

        B = self.n_envs
        self._state = np.zeros((B, self.nstate))
        self._sensordata = np.zeros((B, m.nsensordata))
        self._ctrl = np.zeros((B, self.decimation, m.nu))
        self._state_out = np.zeros((B, self.decimation, self.nstate))
        self._sens_out = np.zeros((B, self.decimation, m.nsensordata))
        self._applied_torque = np.zeros((B, len(TORQUE_JOINTS)))
        self._motor_strength = np.ones((B, len(TORQUE_JOINTS)))
        # what each world's own model was varied to (restored from a snapshot)
        self._friction, self._payload, self._mass_scale = np.ones(B), np.zeros(B), np.ones(B)
        self._floor_geom = m.geom("floor").id
        # MuJoCo's contact friction is the larger of the two geoms' coefficients, so the ground's
        # friction only shows when the wheels' own coefficient is set alike
        self._ground_contact_geoms = np.array([self._floor_geom] + [
            g for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name in spec.wheel_links])
        self._payload_body = m.body(spec.link(spec.gripper_frame).parent).id
        self._base_body = m.body("base").id
        self._grasp_in_parent = np.array(spec.link(spec.gripper_frame).origin_xyz)
        self._commands = np.zeros((B, CMD_DIM))
        self._error_integral = CommandErrorIntegral(B, self.cfg.error_integral_limits)
        self._opening = np.full(B, self.cfg.reset.gripper_opening)
        self._rng = np.random.default_rng(self.cfg.seed)
        # derived from the state, kept until it changes (rows of the worlds reset recomputed):
        # the base and gripper rotation matrices, the observation and the signals
        self._rotations = RowCache(self._compute_rotations)
        self._obs = RowCache(self._compute_observation)
        self._signals = RowCache(self._compute_signals, copy_on_write=True)
        self._derived = (self._rotations, self._obs, self._signals)
        self._signals_view: tuple[dict, Signals] | None = None
        self._view: WorldState | None = None  # state() cache, cleared when the state changes
        self.physics_seconds = 0.0  # wall time spent inside mujoco.rollout (benchmarks read it)
        self._control_log: list[np.ndarray] | None = None
        self._log_start: np.ndarray | None = None
        self._nominal_qpos = self._nominal()
        # what a reset draws around the stance, looked up once: (qpos addresses, lower, upper
        # limits) of the legs and of the arm, and the hip and knee addresses of each leg
        self._reset_joints = [
            (np.array([m.joint(j).qposadr[0] for j in names]),
             *(np.array(x) for x in spec.limits(names)))
            for names in (spec.leg_joints, spec.arm_joints)]
        self._leg_chain = [(m.joint(hip).qposadr[0], m.joint(knee).qposadr[0])
                           for hip, knee in (("l_hip", "l_knee"), ("r_hip", "r_knee"))]
        self._commands[:] = self.nominal_commands()
        self.reset()

    # ---- helpers -----------------------------------------------------------------------------
    def _sensor_slice(self, name: str) -> slice:
        return sensor_slice(self.model, name)

    def _nominal(self) -> np.ndarray:
        qpos = np.zeros(self.mapping.nq_mj)
        qpos[2] = self.spec.stance_base_height()
        qpos[3] = 1.0
        for name, value in self.spec.nominal.items():
            qpos[self.model.joint(name).qposadr[0]] = value
        return qpos

    def nominal_commands(self) -> np.ndarray:
        """Zero velocity and the ready pose's grasp point and orientation as gripper target."""
        d = self._scratch
        d.qpos[:] = self.model.qpos0
        d.qpos[:len(self._nominal_qpos)] = self._nominal_qpos
        d.qvel[:] = 0.0
        mujoco.mj_kinematics(self.model, d)
        site = self.model.site(self.spec.gripper_frame).id
        p_arm = d.site_xpos[site] - d.qpos[0:3] - self._mount
        rotvec = rotvec_of(d.site_xmat[site].reshape(1, 3, 3))[0]
        return np.concatenate([[0.0, 0.0], p_arm, rotvec])

    def _forward_sensors(self, env_ids: np.ndarray) -> None:
        """Sensor values of the stored state of the given worlds (after reset or set_state)."""
        d = self._scratch
        for i in env_ids:
            mujoco.mj_setState(self.model, d, self._state[i], _STATE_SPEC)
            d.ctrl[:] = self._ctrl[i, -1]
            mujoco.mj_forward(self.model, d)
            self._sensordata[i] = d.sensordata

    def _ids(self, env_ids) -> np.ndarray:
        if env_ids is None:
            return np.arange(self.n_envs)
        ids = np.atleast_1d(np.asarray(env_ids, dtype=int))
        if ids.size and (ids.min() < 0 or ids.max() >= self.n_envs):
            raise IndexError(f"env ids must lie in [0, {self.n_envs}), got {ids.tolist()[:8]}")
        return ids

    @property
    def rng(self) -> np.random.Generator:
        """The generator behind reset randomisation (checkpointed by trainers for exact resume)."""
        return self._rng

    @property
    def state_index(self) -> StateIndex:
        return self._index

    @property
    def total_mass(self) -> float:
        """Nominal robot mass [kg] (before payloads or mass randomisation; a scene's objects
        not counted)."""
        m = self.model
        return float(m.body_mass[m.body_rootid == m.body_rootid[self._base_body]].sum())

    @property
    def qpos(self) -> np.ndarray:
        """[B, nq] the robot's MuJoCo qpos (a view)."""
        return self._state[:, self._qpos_slice]

    @property
    def qvel(self) -> np.ndarray:
        """[B, nv] the robot's MuJoCo qvel (a view)."""
        return self._state[:, self._qvel_slice]

    @property
    def full_qpos(self) -> np.ndarray:
        """[B, model.nq] MuJoCo's whole qpos, objects included (viewers draw scenes from it)."""
        return self._state[:, self._full_qpos_slice].copy()

    # ---- scene objects --------------------------------------------------------------------
    def _object_joint(self, name: str):
        if name not in self.object_joints:
            raise KeyError(f"no object joint {name!r} in this scene; its object joints: "
                           f"{list(self.object_joints) or 'none (robot only)'}")
        return self.model.joint(name)

    def object_qpos(self, name: str) -> np.ndarray:
        j = self._object_joint(name)
        adr, n = 1 + int(j.qposadr[0]), len(j.qpos0)
        out = self._state[:, adr:adr + n].copy()
        return out[:, 0] if n == 1 else out

    def object_qvel(self, name: str) -> np.ndarray:
        j = self._object_joint(name)
        m = self.model
        adr = 1 + m.nq + int(j.dofadr[0])
        n = _DOFS.get(int(j.type[0]), 1)
        out = self._state[:, adr:adr + n].copy()
        return out[:, 0] if n == 1 else out

    def scene_sensor(self, name: str) -> np.ndarray:
        try:
            s = self._sensor_slice(name)
        except KeyError:
            raise KeyError(f"no sensor {name!r} in this model") from None
        return self._sensordata[:, s].copy()

    # ---- BatchedWorld ------------------------------------------------------------------------
    def reset(self, env_ids=None) -> np.ndarray:
        ids = self._ids(env_ids)
        n, r, m = len(ids), self.cfg.reset, self.model
        qpos = np.tile(self._nominal_qpos, (n, 1))
        for (adr, lo, hi), std in zip(self._reset_joints, (r.leg_q_noise, r.arm_q_noise)):
            qpos[:, adr] = np.clip(qpos[:, adr] + std * self._rng.standard_normal((n, len(adr))), lo, hi)
        yaw = self._rng.uniform(-r.yaw_range, r.yaw_range, n)
        qpos[:, 3], qpos[:, 6] = np.cos(yaw / 2), np.sin(yaw / 2)
        qpos[:, 4:6] = 0.0
        qpos[:, 0:2] = self._rng.uniform(-r.base_xy_range, r.base_xy_range, (n, 2))
        qpos[:, 2] = self._standing_height(qpos)
        qvel = r.velocity_noise * self._rng.standard_normal((n, self.mapping.nv))
        self._state[ids, self._object_q] = m.qpos0[self.mapping.nq_mj:]  # objects at rest
        self._state[ids, self._object_v] = 0.0
        self._opening[ids] = r.gripper_opening
        self._write_state(ids, qpos, qvel)
        self._applied_torque[ids] = 0.0
        self._error_integral.reset(ids)
        return self.observe()

    def _standing_height(self, qpos: np.ndarray) -> np.ndarray:
        """Base height [m] that puts the lower wheel on the ground with a level base."""
        p = self.spec.params
        drops = []
        for hip, knee in self._leg_chain:
            qh, qk = qpos[:, hip], qpos[:, knee]
            drops.append(p.thigh_length * np.cos(qh) + p.shank_length * np.cos(qh + qk))
        return np.maximum(*drops) - p.hip_xyz[2] + p.wheel_radius

    def _write_state(self, ids: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> None:
        self._changed(ids)
        self._state[ids, 0] = 0.0
        self._state[ids, self._qpos_slice] = qpos
        self._state[ids, self._qvel_slice] = qvel
        self._ctrl[ids] = 0.0
        self._ctrl[np.ix_(ids, np.arange(self.decimation), self._act_arm)] = qpos[:, None, self._index.arm_q]
        self._ctrl[np.ix_(ids, np.arange(self.decimation), self._act_finger)] = (
            self._opening[ids, None, None] * self.spec.params.finger_stroke)
        self._forward_sensors(ids)

    def set_state(self, qpos, qvel, env_ids=None) -> None:
        ids = self._ids(env_ids)
        qpos, qvel = np.asarray(qpos, float), np.asarray(qvel, float)
        nq, nv = self.mapping.nq_mj, self.mapping.nv
        if qpos.shape != (len(ids), nq) or qvel.shape != (len(ids), nv):
            raise ValueError(f"set_state wants the robot's qpos {(len(ids), nq)} and qvel "
                             f"{(len(ids), nv)}, got {qpos.shape} and {qvel.shape}")
        if not (np.isfinite(qpos).all() and np.isfinite(qvel).all()):
            raise ValueError("set_state got non-finite qpos or qvel")
        qpos = qpos.copy()
        qpos[:, 3:7] /= np.linalg.norm(qpos[:, 3:7], axis=1, keepdims=True)
        self._write_state(ids, qpos, qvel)

    def step(self, action) -> np.ndarray:
        action = check_action(action, self.n_envs)
        tau = self._mapper.torques(action, self.qvel[:, self._torque_v]) * self._motor_strength
        self._ctrl[:, :, self._act_torque] = tau[:, None, :]
        self._ctrl[:, :, self._act_arm] = self._mapper.arm_targets(action)[:, None, :]
        self._ctrl[:, :, self._act_finger] = (self._opening * self.spec.params.finger_stroke)[:, None, None]
        self._refresh_constants()
        t0 = time.perf_counter()
        self._rollout.rollout(self._models, self._datas, self._state, self._ctrl,
                              control_spec=mujoco.mjtState.mjSTATE_CTRL, skip_checks=True,
                              nstep=self.decimation, initial_warmstart=None,
                              state=self._state_out, sensordata=self._sens_out, chunk_size=None)
        self.physics_seconds += time.perf_counter() - t0
        if self._control_log is not None:
            self._control_log.append(self._ctrl[:, 0].copy())
        self._changed()
        self._state[:] = self._state_out[:, -1]
        self._sensordata[:] = self._sens_out[:, -1]
        self._applied_torque[:] = tau
        vel_yaw, yaw_rate = velocity_in_yaw_frame(self.qpos, self.qvel,
                                                  self._rotations.get()["base"])
        self._error_integral.update(vel_yaw[:, 0], yaw_rate, self._commands, self.control_dt)
        return self.observe()

    def _changed(self, ids: np.ndarray | None = None) -> None:
        """The state of worlds `ids` (None: all) changed: what is derived from it is stale."""
        self._view = None
        for cache in self._derived:
            cache.clear() if ids is None else cache.mark(ids)

    def observe(self) -> np.ndarray:
        return self._obs.get()["obs"].copy()

    def _compute_rotations(self, rows) -> dict[str, np.ndarray]:
        return {"base": quat_wxyz_to_matrix(self.qpos[rows, 3:7]),
                "gripper": quat_wxyz_to_matrix(self._sensordata[rows, self._sens["gripper_quat"]])}

    def _compute_observation(self, rows) -> dict[str, np.ndarray]:
        sd, rot = self._sensordata[rows], self._rotations.get()
        return {"obs": compute_observation(
            self.qpos[rows], self.qvel[rows], sd[:, self._sens["gripper_pos"]],
            sd[:, self._sens["gripper_quat"]], self._commands[rows], self._index, self._mount,
            self._error_integral.value[rows], base_rot=rot["base"][rows],
            gripper_rot=rot["gripper"][rows])}

    def state(self) -> WorldState:
        """Both views of the state (cached until it changes; its arrays are read-only)."""
        if self._view is None:
            qpos, qvel = self.qpos.copy(), self.qvel.copy()
            view = WorldState(self._state[:, 0].copy(), qpos, qvel,
                              self.mapping.q_mj_to_pin(qpos), self.mapping.v_mj_to_pin(qpos, qvel))
            for a in (view.time, view.qpos, view.qvel, view.q, view.v):
                a.flags.writeable = False
            self._view = view
        return self._view

    def signals(self) -> Signals:
        """Physical signals of the current state (cached until the state changes; read-only)."""
        fields = self._signals.get()
        if self._signals_view is None or self._signals_view[0] is not fields:
            sd = fields["_sensordata"]
            view = Signals(**{k: v for k, v in fields.items() if k != "_sensordata"},
                           clearance_of=partial(self._arm_clearance, sd))
            self._signals_view = (fields, view)  # one object per state: arm_clearance once
        return self._signals_view[1]

    def _compute_signals(self, rows) -> dict[str, np.ndarray]:
        # copies, never views of the live arrays: a Signals handed out keeps its values after
        # the next step or reset
        sd, qpos = np.array(self._sensordata[rows]), self.qpos[rows]
        rot = self._rotations.get()
        base_rot = np.array(rot["base"][rows])
        yaw = yaw_of(base_rot)
        grip = sd[:, self._sens["gripper_pos"]]
        vel_yaw, yaw_rate = velocity_in_yaw_frame(qpos, self.qvel[rows], base_rot)
        fields = dict(
            base_pos_world=qpos[:, 0:3].copy(),
            base_rot_world=base_rot,
            base_yaw=yaw,
            base_vel_yaw=vel_yaw,
            yaw_rate=yaw_rate,
            gripper_pos_world=grip,
            gripper_pos_arm=world_to_arm_frame(grip, qpos[:, 0:3], yaw, self._mount),
            gripper_rot_world=np.array(rot["gripper"][rows]),
            base_com_world=sd[:, self._sens["base_com"]],
            arm_com_world=sd[:, self._sens["arm_com"]],
            arm_contact_force=np.stack([sd[:, s] for s in self._sens_contact], axis=1),
            applied_torque=self._applied_torque[rows].copy(),
            arm_torque=np.stack([sd[:, s][:, 0] for s in self._sens_arm_torque], axis=1),
            wheel_slip=np.stack([wheel_slip(sd[:, v], sd[:, w], sd[:, a],
                                            self.spec.params.wheel_radius)
                                 for v, w, a in self._sens_wheel], axis=1),
            _sensordata=sd)
        return fields

    def set_commands(self, commands, env_ids=None) -> None:
        ids = self._ids(env_ids)
        commands = np.asarray(commands, dtype=float)
        if commands.shape != (len(ids), CMD_DIM):
            raise ValueError(f"commands must have shape ({len(ids)}, {CMD_DIM}): vx, wz, gripper "
                             f"target xyz (arm frame), target rotvec; got {commands.shape}")
        if not np.isfinite(commands).all():
            raise ValueError("commands contain NaN or inf")
        self._commands[ids] = commands
        if self._obs.filled:  # commands enter the observation only through their slice
            self._obs.peek()["obs"][ids, _OBS_COMMANDS] = commands

    @property
    def commands(self) -> np.ndarray:
        return self._commands.copy()

    @property
    def gripper_opening(self) -> np.ndarray:
        """[B] the commanded gripper opening in [0, 1] (as clipped by set_gripper)."""
        return self._opening.copy()

    def set_gripper(self, opening) -> None:
        opening = np.broadcast_to(np.asarray(opening, dtype=float), (self.n_envs,))
        if not np.isfinite(opening).all():
            raise ValueError("gripper opening contains NaN or inf")
        self._opening[:] = np.clip(opening, 0.0, 1.0)

    # ---- disturbances and domain randomisation ------------------------------------------------
    def _model_of(self, i: int) -> mujoco.MjModel:
        """World i's own model copy (made on first use), so that varying it touches no other."""
        if not self._own_model[i]:
            self._models[i] = copy.deepcopy(self.model)
            self._own_model[i] = True
        return self._models[i]

    @property
    def physics_models(self) -> list[mujoco.MjModel]:
        """The model each world steps (a world's own copy once friction, payload or mass vary);
        what a raw `mujoco.rollout` of these worlds takes."""
        self._refresh_constants()
        return list(self._models)

    def _refresh_constants(self) -> None:
        """`mj_setConst` once for each world whose masses changed since its last step (a reset
        draws a payload and a mass scale: one call instead of two)."""
        for i in self._const_stale:
            mujoco.mj_setConst(self._models[i], self._scratch)
        self._const_stale.clear()

    def _per_env(self, value, env_ids, name: str) -> tuple[np.ndarray, np.ndarray]:
        ids = self._ids(env_ids)
        value = np.broadcast_to(np.asarray(value, dtype=float), (len(ids),))
        if not np.isfinite(value).all():
            raise ValueError(f"{name} contains NaN or inf")
        return ids, value

    def set_friction(self, mu, env_ids=None) -> None:
        ids, mu = self._per_env(mu, env_ids, "friction")
        if (mu <= 0).any():
            raise ValueError("friction must be positive")
        for i, v in zip(ids, mu):
            self._model_of(i).geom_friction[self._ground_contact_geoms, 0] = v
        self._friction[ids] = mu

    def set_payload(self, mass, env_ids=None) -> None:
        ids, mass = self._per_env(mass, env_ids, "payload")
        if (mass < 0).any():
            raise ValueError("payload mass must be >= 0")
        b = self._payload_body
        m0, c0, i0 = self.model.body_mass[b], self.model.body_ipos[b], self.model.body_inertia[b]
        for i, extra in zip(ids, mass):
            mi = self._model_of(i)
            total = m0 + extra
            com = (m0 * c0 + extra * self._grasp_in_parent) / total
            # parallel-axis shift of the link's own inertia; the payload is a point mass
            d_link, d_load = c0 - com, self._grasp_in_parent - com
            inertia = (i0 + m0 * (d_link @ d_link - d_link ** 2)
                       + extra * (d_load @ d_load - d_load ** 2))
            mi.body_mass[b], mi.body_ipos[b], mi.body_inertia[b] = total, com, inertia
        self._const_stale.update(ids.tolist())  # derived constants follow the new mass
        self._payload[ids] = mass

    def set_mass_scale(self, scale, env_ids=None) -> None:
        ids, scale = self._per_env(scale, env_ids, "mass scale")
        if (scale <= 0).any():
            raise ValueError("mass scale must be positive")
        b = self._base_body
        for i, s in zip(ids, scale):
            mi = self._model_of(i)
            mi.body_mass[b] = self.model.body_mass[b] * s
            mi.body_inertia[b] = self.model.body_inertia[b] * s
        self._const_stale.update(ids.tolist())
        self._mass_scale[ids] = scale

    def set_motor_strength(self, scale, env_ids=None) -> None:
        ids = self._ids(env_ids)
        scale = np.broadcast_to(np.asarray(scale, dtype=float).reshape(len(ids), -1),
                                (len(ids), len(TORQUE_JOINTS)))
        if not np.isfinite(scale).all() or (scale < 0).any():
            raise ValueError("motor strength must be finite and >= 0")
        self._motor_strength[ids] = scale

    def push(self, delta_v_world, env_ids=None) -> None:
        ids = self._ids(env_ids)
        dv = np.asarray(delta_v_world, dtype=float).reshape(len(ids), 3)
        if not np.isfinite(dv).all():
            raise ValueError("push velocity contains NaN or inf")
        self._state[ids, self._qvel_slice.start:self._qvel_slice.start + 3] += dv
        self._changed(ids)

    # ---- control log (benchmarks replay what a run applied) ------------------------------------
    def start_control_log(self) -> None:
        """Record the physics state now and the controls of every following step."""
        self._log_start, self._control_log = self._state.copy(), []

    def stop_control_log(self) -> tuple[np.ndarray, np.ndarray]:
        """(state at the start [B, nstate], controls [B, T, nu]) of the logged steps."""
        if self._control_log is None:
            raise RuntimeError("start_control_log() was not called")
        start, log = self._log_start, self._control_log
        self._log_start, self._control_log = None, None
        return start, np.stack(log, axis=1) if log else np.zeros((self.n_envs, 0, self.model.nu))

    # ---- snapshots ------------------------------------------------------------------------------
    _SNAPSHOT = ("_state", "_ctrl", "_sensordata", "_commands", "_opening", "_applied_torque",
                 "_motor_strength", "_friction", "_payload", "_mass_scale", "_own_model")

    def state_dict(self) -> dict[str, np.ndarray]:
        """Everything that the next steps depend on (physics state, controls, commands, the
        per-world model variations), as arrays; the reset generator is checkpointed apart."""
        out = {k.lstrip("_"): getattr(self, k).copy() for k in self._SNAPSHOT}
        out["error_integral"] = self._error_integral.value.copy()
        return out

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        for k in self._SNAPSHOT:
            value = np.asarray(state[k.lstrip("_")])
            if value.shape != getattr(self, k).shape:
                raise ValueError(f"world snapshot {k.lstrip('_')} has shape {value.shape}, this "
                                 f"world {getattr(self, k).shape}: another batch size?")
        varied = np.flatnonzero(np.asarray(state["own_model"], bool))
        for k in self._SNAPSHOT:
            if k != "_own_model":  # set below, as the varied worlds get their model copies
                getattr(self, k)[...] = state[k.lstrip("_")]
        # snapshots written before the observation had the integrals: zero
        self._error_integral.value[...] = state.get("error_integral", 0.0)
        if varied.size:
            self.set_friction(self._friction[varied], varied)
            self.set_payload(self._payload[varied], varied)
            self.set_mass_scale(self._mass_scale[varied], varied)
        self._changed()

    def close(self) -> None:
        if self._rollout is not None:
            self._rollout.close()
            self._rollout = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown
            pass
