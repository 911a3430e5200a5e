"""The soccer scene as MJCF, generated from the same params as the paper scene.

One builder serves every physics engine (MJX here, C MuJoCo later), so they all
step the same model. Layout (world frame as in the paper scene: field centred at
the origin, goal on the top line y = +field_size / 2, heading 0 = +x):

- floor: a plane (green). No walls: leaving the field ends the trial.
- goal: a flat blue board, goal_width x goal_height, standing on the top line. It
  is visual only (the ball passes through it into the goal); its vertical edges
  are what the camera calls the posts. Two collision-only capsule posts stand just
  outside the mouth so the ball can hit them.
- ball: red sphere on three slide joints + a ball joint (not a freejoint, so the
  translational damping that gives the paper's x0.8 per tick decay can be set apart
  from the rotation). It rolls on the floor; its centre of mass may be eccentric.
- robot: a box chassis (robot_length x robot_width) with two driven wheels on
  hinges. In place of a caster the chassis has no pitch and roll freedom (joints
  slide x, y, z and hinge yaw): a caster's job is to hold the chassis level without
  resisting motion, and removing those two degrees of freedom does exactly that,
  frictionlessly, with no contact to solve and no tipping or rocking under the
  paper's 11 m/s^2 command steps. The weight rests on the wheels, so their grip is
  what the friction param says. The wheels collide as spheres (one contact each,
  the same rolling kinematics on a plane as a disc).
  The camera sits at the robot centre at camera.height, horizontal, looking
  forward; its vertical fovy gives the paper's 36 deg horizontal angle on the
  image's aspect ratio.
- wheels: velocity servos whose set-point follows the command through a
  first-order filter (dyntype filterexact): the paper's ~100 ms motor settling,
  integrated exactly as the paper scene does (the filter takes motor_lag less the
  servo's own few ms, see `filter_lag`).

Only the contacts that matter are generated, as explicit <pair>s (every geom has
contype = conaffinity = 0): wheels-floor, ball-floor, ball-chassis
and ball-posts.

The wheel track is narrower than the paper's effective wheel base W (0.458 m for
1.1 m/s and 4.8 rad/s, wider than the 0.31 m robot): `wheel_targets` maps a
paper command (vl, vr) at base W to rim speeds at the physical track with the same
v = (vl + vr) / 2 and omega = (vr - vl) / W, so the robot moves as the paper's.

Tuned for speed without losing the paper scene's motion (measured on C MuJoCo and
MJX alike, 30 ticks from rest, nothing touching): timestep tick / 4 = 8.25 ms, Newton
with 3 iterations (2 suffice for driving but leave impacts unconverged: the kicked
ball jumps) and one line-search step, elliptic friction cones (pyramidal ones let the
spins creep, 0.13 rad off after 1 s), implicitfast integration. The robot then ends
within 5 mm and 0.004 rad of the paper scene for each primitive held, within 6 mm and
0.013 rad for random sequences. The ball-chassis bounce is near elastic (ball leaves
at 1.6-2.5 x the robot's speed, 2 being elastic) and the rolling ball loses x0.8 per
tick as in the paper scene.

`MjxParams` holds the physics; `MjxSceneParams` is `SoccerParams` plus a
`physics` field, so code written for the paper scene's params runs unchanged.
`MjxParams.standin()` is the "real robot" stand-in: a physics stand-in for the
paper's real-robot disturbances (the 128 x 120 image with features / 4 in whole
pixels, 1 px sensor noise, tyres of friction 0.6 that slip under the 11-22 m/s^2 the
commands ask for, a ball whose centre of mass is 8 mm off centre), not a real robot.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sensorseg_jax.params import ParamError, SoccerParams, _check
from sensorseg_jax.pytree import is_concrete, pytree_dataclass, static

WHEEL_MASS = 0.05  # kg each
ROBOT_GROUP = 2  # geom group of the robot's own body: hidden from its own camera
COLLISION_GROUP = 3  # collision-only geoms (posts): hidden in renders
CAMERA_NAME = "robot_cam"

# Geom names the engines look up.
WHEEL_GEOMS = ("wheel_l", "wheel_r")


@pytree_dataclass
class MjxParams:
    """Physics of the MJX scene, and the "real robot" stand-in options.

    Fields marked "baked" are written into the MJCF; the others are also applied to
    the compiled model on every step (so they can be traced and swept with vmap).
    """

    substeps: int = static(4)  # physics steps per 33 ms tick (timestep = tick / substeps)
    solver_iterations: int = static(3)  # Newton iterations: 2 suffice for driving, impacts need 3
    ls_iterations: int = static(1)  # line search: one step converges here (trajectories identical
    # to 4 steps, measured), and MJX runs them all: 1.5x faster
    robot_mass: float = 3.0  # kg, chassis (baked)
    ball_mass: float = 0.05  # kg: << robot, as the paper says
    wheel_radius: float = 0.03  # m (baked)
    wheel_friction: float = 2.5  # wheel-floor: high enough that the wheels do not slip at
    # the paper's accelerations (11 m/s^2 on a command step)
    ball_friction: float = 1.0  # ball-floor: the ball rolls
    servo_gain: float = 800.0  # N per m/s of rim-speed error (baked into the servo)
    wheel_armature: float = 0.003  # kg m^2, motor + gearbox inertia at the wheel (baked): keeps
    # the speed servo well conditioned against the soft contacts
    cone: str = static("elliptic")  # friction cone; pyramidal is cheaper but lets spins creep
    kick_dampratio: float = 0.4  # ball-chassis and ball-post contacts: near-elastic bounce
    kick_friction: float = 0.1  # ... and their (small) friction (MJX's elliptic cones need
    # condim 3; the paper's bounce is frictionless)
    ball_com_offset: float = 0.0  # m, eccentric ball centre of mass (stand-in)
    image_scale: float = 1.0  # 0.25: the 128 x 120 image, x1..x4 divided by 4 (stand-in)
    noise_px: float = 0.0  # sensor noise std, px of the (scaled) image (stand-in)
    quantize: bool = static(False)  # round x1..x4 to whole pixels (stand-in)

    @classmethod
    def standin(cls, **changes) -> "MjxParams":
        """The paper's real-robot disturbances, modelled: a physics stand-in, not a real robot.

        Reduced 128 x 120 image (features / 4, whole pixels), sensor noise, wheel slip
        from finite tyre friction, a ball whose centre of mass is off its centre.
        """
        base = dict(
            image_scale=0.25, noise_px=1.0, quantize=True, wheel_friction=0.6, ball_com_offset=0.008
        )
        return cls(**{**base, **changes})

    def validate(self) -> "MjxParams":
        for name in ("substeps", "solver_iterations", "ls_iterations"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise ParamError(f"physics.{name}={value!r} must be an int >= 1")
        if self.cone not in ("elliptic", "pyramidal"):
            raise ParamError(f"physics.cone={self.cone!r} must be 'elliptic' or 'pyramidal'")
        for name in (
            "robot_mass",
            "ball_mass",
            "wheel_radius",
            "wheel_friction",
            "servo_gain",
            "wheel_armature",
            "kick_dampratio",
            "image_scale",
        ):
            _check(f"physics.{name}", getattr(self, name), lambda v: v > 0, "must be > 0")
        for name in ("ball_friction", "kick_friction", "noise_px", "ball_com_offset"):
            _check(f"physics.{name}", getattr(self, name), lambda v: v >= 0, "must be >= 0")
        return self


@pytree_dataclass
class MjxSceneParams(SoccerParams):
    """SoccerParams (geometry, speeds, camera, events) plus the MJX physics."""

    physics: MjxParams = MjxParams()
    walls: bool = static(False)  # the MJCF has no walls: its field is open

    def validate(self) -> "MjxSceneParams":
        SoccerParams.validate(self)
        self.physics.validate()
        if self.walls:
            raise ParamError(
                "walls=True is not built into the MJCF scenes (mjx, mujoco_c) yet: "
                "their field is open; use walls=False"
            )
        if all(map(is_concrete, (self.ball_diameter, self.physics.ball_com_offset))):
            if np.max(self.physics.ball_com_offset) >= 0.5 * np.min(self.ball_diameter):
                raise ParamError(
                    f"physics.ball_com_offset={self.physics.ball_com_offset} must be "
                    f"< the ball radius {0.5 * np.min(self.ball_diameter)}"
                )
        if all(map(is_concrete, (self.robot_width, self.physics.wheel_radius))):
            if 4 * np.max(self.physics.wheel_radius) >= np.min(self.robot_width):
                raise ParamError(
                    f"physics.wheel_radius={self.physics.wheel_radius} does not fit "
                    f"robot_width={self.robot_width}"
                )
        return self

    @property
    def observed_camera(self):
        """The camera the features are computed with (the stand-in's reduced image)."""
        s = self.physics.image_scale
        cam = self.camera
        return cam.replace(image_width=cam.image_width * s, image_height=cam.image_height * s)


# Fields written into the MJCF: a model built for one value cannot run another.
BAKED_FIELDS = (
    "field_size",
    "goal_width",
    "goal_height",
    "robot_width",
    "robot_length",
    "ball_diameter",
    "camera.height",
    "camera.fov_deg",
    "camera.image_width",
    "camera.image_height",
    "physics.robot_mass",
    "physics.wheel_radius",
    "physics.servo_gain",
    "physics.wheel_armature",
)


def baked_values(params: MjxSceneParams) -> dict:
    out = {}
    for name in BAKED_FIELDS:
        value = params
        for part in name.split("."):
            value = getattr(value, part)
        out[name] = value
    return out


def check_baked(params: MjxSceneParams, built: MjxSceneParams) -> None:
    """Raise if concrete `params` differ from the ones the model was built with."""
    for name, value in baked_values(params).items():
        ref = baked_values(built)[name]
        if is_concrete(value) and not np.allclose(np.asarray(value), np.asarray(ref)):
            raise ParamError(
                f"{name}={value!r} differs from the value {ref!r} this scene's MJCF was "
                f"built with; build a scene for it: make_scene('mjx', params=...)"
            )


# --- derived numbers shared by the MJCF and the per-step overrides -----------------
def track(params: MjxSceneParams):
    """Distance between the wheels' contact points (inside the chassis)."""
    return params.robot_width - 2.0 * params.physics.wheel_radius


def ball_damping(params: MjxSceneParams, xp=np):
    """Translational damping (N s/m) giving speed x ball_decay per ball_decay_period for a rolling ball.

    A rolling solid sphere carries 1.4 m of translational inertia (m + I / r^2).
    """
    rate = -xp.log(params.ball_decay) / params.ball_decay_period
    return 1.4 * params.physics.ball_mass * rate


def servo_lag(params: MjxSceneParams, xp=np):
    """Time constant of the wheel speed servo itself (s), from the inertia it drives.

    Per wheel: half the robot's mass when driving straight, its yaw inertia at the
    half track when spinning (their mean), plus the armature at the rim.
    """
    ph = params.physics
    m_drive = 0.5 * (ph.robot_mass + 2 * WHEEL_MASS)
    m_spin = robot_inertia(params, xp)[2] / (2.0 * (0.5 * track(params)) ** 2)
    return (0.5 * (m_drive + m_spin) + ph.wheel_armature / ph.wheel_radius**2) / ph.servo_gain


def filter_lag(params: MjxSceneParams, xp=np):
    """The command filter's time constant: motor_lag less the servo's own lag.

    The paper's ~100 ms is the settling of the whole wheel; the servo adds its own
    few ms, so the filter takes the rest (never less than a fifth of motor_lag).
    """
    return xp.maximum(params.motor_lag - servo_lag(params, xp), 0.2 * params.motor_lag)


def chassis_box(params: MjxSceneParams, xp=np):
    """(bottom, top) heights of the chassis box: low, spanning the ball centre."""
    r_wheel = params.physics.wheel_radius
    return 0.4 * r_wheel, xp.maximum(params.ball_diameter + 0.02, 3.0 * r_wheel)


def robot_inertia(params: MjxSceneParams, xp=np):
    """Principal inertia of the chassis (uniform box)."""
    lo, hi = chassis_box(params, xp)
    m, h = params.physics.robot_mass, hi - lo
    return (
        m * (params.robot_width**2 + h**2) / 12,
        m * (params.robot_length**2 + h**2) / 12,
        m * (params.robot_length**2 + params.robot_width**2) / 12,
    )


def wheel_targets(commands, params: MjxSceneParams):
    """Paper (vl, vr) rim speeds at the effective base W -> physical rim speeds at the track.

    Same v and omega: v = (vl + vr) / 2, omega = (vr - vl) / W. Works on [..., 2] arrays.
    """
    vl, vr = commands[..., 0], commands[..., 1]
    v = 0.5 * (vl + vr)
    half_diff = 0.5 * (vr - vl) * track(params) / params.wheel_base
    return v - half_diff, v + half_diff


def fovy_deg(camera) -> float:
    """Vertical field of view that gives `fov_deg` horizontally on a width x height image."""
    f = 0.5 * camera.image_width / np.tan(np.deg2rad(0.5 * camera.fov_deg))
    return float(np.rad2deg(2.0 * np.arctan(0.5 * camera.image_height / f)))


def _f(x) -> str:
    return f"{float(np.asarray(x)):.6g}"


def build_mjcf(params: MjxSceneParams | None = None) -> str:
    """The MJCF text of the soccer scene for concrete `params` (default: the paper's)."""
    p = (params or MjxSceneParams()).validate()
    ph = p.physics
    for name, value in baked_values(p).items():
        if not is_concrete(value) or np.ndim(value) != 0:
            raise ParamError(f"{name} must be a concrete scalar to build the MJCF, got {value!r}")
    half = 0.5 * float(p.field_size)
    r_ball = 0.5 * float(p.ball_diameter)
    r_wheel = float(ph.wheel_radius)
    hl, hw = 0.5 * float(p.robot_length), 0.5 * float(p.robot_width)
    wheel_y = 0.5 * float(track(p))
    com_z = r_wheel  # low: batteries at the bottom
    box_lo, box_hi = map(float, chassis_box(p))
    box_h = 0.5 * (box_hi - box_lo)
    m = float(ph.robot_mass)
    ixx, iyy, izz = map(float, robot_inertia(p))
    m_wheel = WHEEL_MASS
    i_wheel = 0.5 * m_wheel * r_wheel**2
    m_ball = float(ph.ball_mass)
    i_ball = 0.4 * m_ball * r_ball**2
    post_r = 0.02
    post_x = 0.5 * float(p.goal_width) + post_r
    goal_h = float(p.goal_height)
    board_t = 0.005
    cam = p.camera
    kv = float(ph.servo_gain)
    dt = float(p.tick) / ph.substeps
    kick = (
        f'condim="3" friction="{_f(ph.kick_friction)} {_f(ph.kick_friction)}" '
        f'solref="0.01 {_f(ph.kick_dampratio)}"'
    )
    # The stiffest contact the timestep allows (MuJoCo wants timeconst >= 2 dt): less
    # sinking of the wheels, so their rolling radius stays put.
    wheel_solref = f'solref="{_f(2 * dt)} 1"'
    return f"""<mujoco model="sensorseg_soccer">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{_f(dt)}" iterations="{ph.solver_iterations}" ls_iterations="{ph.ls_iterations}"
          integrator="implicitfast" solver="Newton" cone="{ph.cone}"/>
  <visual>
    <global offwidth="{int(cam.image_width)}" offheight="{int(cam.image_height)}"/>
    <quality offsamples="0" shadowsize="0"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
    <map znear="0.002" zfar="20"/>
  </visual>
  <statistic extent="{_f(2 * half)}" center="0 0 0"/>
  <default>
    <geom contype="0" conaffinity="0" condim="1" friction="0 0 0"/>
  </default>
  <asset>
    <material name="field" rgba="0.15 0.45 0.15 1" specular="0" shininess="0"/>
    <material name="ball" rgba="1 0 0 1" emission="0.6" specular="0" shininess="0"/>
    <material name="goal" rgba="0 0 1 1" emission="0.6" specular="0" shininess="0"/>
    <material name="post" rgba="0.85 0.85 0.85 1" specular="0"/>
    <material name="robot" rgba="0.3 0.3 0.3 1" specular="0"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="{_f(half + 2)} {_f(half + 2)} 0.1" material="field"/>
    <geom name="goal_board" type="box" pos="0 {_f(half + board_t)} {_f(0.5 * goal_h)}"
          size="{_f(0.5 * float(p.goal_width))} {_f(board_t)} {_f(0.5 * goal_h)}" material="goal"/>
    <geom name="post_l" type="capsule" fromto="{_f(-post_x)} {_f(half)} {_f(post_r)} {_f(-post_x)} {_f(half)} {_f(goal_h)}"
          size="{_f(post_r)}" material="post" group="{COLLISION_GROUP}"/>
    <geom name="post_r" type="capsule" fromto="{_f(post_x)} {_f(half)} {_f(post_r)} {_f(post_x)} {_f(half)} {_f(goal_h)}"
          size="{_f(post_r)}" material="post" group="{COLLISION_GROUP}"/>
    <camera name="overview" pos="0 {_f(-1.3 * half - 1)} {_f(1.6 * half)}" xyaxes="1 0 0 0 0.7 0.714"/>

    <body name="ball" pos="0 0 {_f(r_ball)}">
      <joint name="ball_x" type="slide" axis="1 0 0" damping="0"/>
      <joint name="ball_y" type="slide" axis="0 1 0" damping="0"/>
      <joint name="ball_z" type="slide" axis="0 0 1" damping="0"/>
      <joint name="ball_rot" type="ball"/>
      <inertial pos="{_f(ph.ball_com_offset)} 0 0" mass="{_f(m_ball)}" diaginertia="{_f(i_ball)} {_f(i_ball)} {_f(i_ball)}"/>
      <geom name="ball" type="sphere" size="{_f(r_ball)}" material="ball"/>
    </body>

    <body name="robot" pos="0 0 0">
      <joint name="robot_x" type="slide" axis="1 0 0"/>
      <joint name="robot_y" type="slide" axis="0 1 0"/>
      <joint name="robot_z" type="slide" axis="0 0 1" damping="{_f(100 * m)}"/>
      <joint name="robot_yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 {_f(com_z)}" mass="{_f(m)}" diaginertia="{_f(ixx)} {_f(iyy)} {_f(izz)}"/>
      <geom name="chassis" type="box" pos="0 0 {_f(box_lo + box_h)}" size="{_f(hl)} {_f(hw)} {_f(box_h)}"
            material="robot" group="{ROBOT_GROUP}"/>
      <camera name="{CAMERA_NAME}" pos="0 0 {_f(cam.height)}" xyaxes="0 -1 0 0 0 1" fovy="{fovy_deg(cam):.6f}"/>
      <body name="wheel_l" pos="0 {_f(wheel_y)} {_f(r_wheel)}">
        <joint name="wheel_l" type="hinge" axis="0 1 0" armature="{_f(ph.wheel_armature)}"/>
        <inertial pos="0 0 0" mass="{m_wheel}" diaginertia="{_f(i_wheel)} {_f(i_wheel)} {_f(i_wheel)}"/>
        <geom name="wheel_l" type="sphere" size="{_f(r_wheel)}" material="robot" group="{ROBOT_GROUP}"/>
      </body>
      <body name="wheel_r" pos="0 {_f(-wheel_y)} {_f(r_wheel)}">
        <joint name="wheel_r" type="hinge" axis="0 1 0" armature="{_f(ph.wheel_armature)}"/>
        <inertial pos="0 0 0" mass="{m_wheel}" diaginertia="{_f(i_wheel)} {_f(i_wheel)} {_f(i_wheel)}"/>
        <geom name="wheel_r" type="sphere" size="{_f(r_wheel)}" material="robot" group="{ROBOT_GROUP}"/>
      </body>
    </body>
  </worldbody>
  <contact>
    <pair name="wheel_l_floor" geom1="floor" geom2="wheel_l" condim="3" {wheel_solref} friction="{_f(ph.wheel_friction)} {_f(ph.wheel_friction)}"/>
    <pair name="wheel_r_floor" geom1="floor" geom2="wheel_r" condim="3" {wheel_solref} friction="{_f(ph.wheel_friction)} {_f(ph.wheel_friction)}"/>
    <pair name="ball_floor" geom1="floor" geom2="ball" condim="3" friction="{_f(ph.ball_friction)} {_f(ph.ball_friction)}"/>
    <pair name="ball_chassis" geom1="ball" geom2="chassis" {kick}/>
    <pair name="ball_post_l" geom1="ball" geom2="post_l" {kick}/>
    <pair name="ball_post_r" geom1="ball" geom2="post_r" {kick}/>
  </contact>
  <actuator>
    <general name="wheel_l" joint="wheel_l" gear="{_f(r_wheel)}" dyntype="filterexact" dynprm="{_f(filter_lag(p))}"
             gaintype="fixed" gainprm="{_f(kv)}" biastype="affine" biasprm="0 0 {_f(-kv)}"/>
    <general name="wheel_r" joint="wheel_r" gear="{_f(r_wheel)}" dyntype="filterexact" dynprm="{_f(filter_lag(p))}"
             gaintype="fixed" gainprm="{_f(kv)}" biastype="affine" biasprm="0 0 {_f(-kv)}"/>
  </actuator>
</mujoco>
"""


def build_model(params: MjxSceneParams | None = None):
    """Compiled `mujoco.MjModel` of `build_mjcf(params)`, with the derived damping set."""
    import mujoco

    p = params or MjxSceneParams()
    model = mujoco.MjModel.from_xml_string(build_mjcf(p))
    apply_to_mjmodel(model, p)
    return model


@dataclasses.dataclass(frozen=True)
class ModelIndex:
    """Addresses in the compiled model of the quantities the engines read and set."""

    robot_qpos: int  # slide x, y, z, hinge yaw (consecutive)
    robot_dof: int
    ball_qpos: int  # slide x y z, then the ball joint quaternion
    ball_dof: int
    wheel_pairs: tuple[int, int]
    ball_floor_pair: int
    kick_pairs: tuple[int, ...]
    ball_body: int
    actuators: tuple[int, int]

    @classmethod
    def of(cls, model) -> "ModelIndex":
        import mujoco

        def jid(name):
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

        def pid(name):
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_PAIR, name)

        return cls(
            robot_qpos=int(model.jnt_qposadr[jid("robot_x")]),
            robot_dof=int(model.jnt_dofadr[jid("robot_x")]),
            ball_qpos=int(model.jnt_qposadr[jid("ball_x")]),
            ball_dof=int(model.jnt_dofadr[jid("ball_x")]),
            wheel_pairs=(pid("wheel_l_floor"), pid("wheel_r_floor")),
            ball_floor_pair=pid("ball_floor"),
            kick_pairs=(pid("ball_chassis"), pid("ball_post_l"), pid("ball_post_r")),
            ball_body=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "ball"),
            actuators=(0, 1),
        )


def tunable_values(params: MjxSceneParams, xp=np) -> dict:
    """The model numbers that follow array-valued params (set on every step by MJX)."""
    ph = params.physics
    return dict(
        timestep=params.tick / ph.substeps,
        filter_lag=filter_lag(params, xp),
        wheel_friction=ph.wheel_friction,
        ball_friction=ph.ball_friction,
        ball_damping=ball_damping(params, xp),
        ball_com_offset=ph.ball_com_offset,
    )


def apply_to_mjmodel(model, params: MjxSceneParams) -> None:
    """Set `tunable_values` on a C `MjModel` in place (what MJX does per step)."""
    apply_tunables(model, tunable_values(params))


def apply_tunables(model, values: dict) -> None:
    """Set a `tunable_values` dict (plain numbers) on a C `MjModel` in place."""
    idx = ModelIndex.of(model)
    v = {k: float(np.asarray(x)) for k, x in values.items()}
    model.opt.timestep = v["timestep"]
    for a in idx.actuators:
        model.actuator_dynprm[a, 0] = v["filter_lag"]
    for pr in idx.wheel_pairs:
        model.pair_friction[pr, :2] = v["wheel_friction"]
        model.pair_solref[pr, 0] = 2.0 * v["timestep"]
    model.pair_friction[idx.ball_floor_pair, :2] = v["ball_friction"]
    model.dof_damping[idx.ball_dof : idx.ball_dof + 3] = v["ball_damping"]
    model.body_ipos[idx.ball_body, 0] = v["ball_com_offset"]


__all__ = [
    "MjxParams",
    "MjxSceneParams",
    "build_mjcf",
    "build_model",
    "ModelIndex",
    "tunable_values",
    "apply_to_mjmodel",
    "apply_tunables",
    "wheel_targets",
    "ball_damping",
    "fovy_deg",
    "check_baked",
    "BAKED_FIELDS",
    "ROBOT_GROUP",
    "COLLISION_GROUP",
    "CAMERA_NAME",
]
