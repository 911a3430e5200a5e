"""Scene parameters: the paper's numbers, each a field with the paper's default.

Params are pytrees separate from state (gymnax style): any array-valued field can
be swept with `vmap`. Static fields fix shapes or code paths. `validate` gives a
clear error naming the bad field; it checks concrete values and skips tracers.

Jitted functions take the params as a traced argument, never in a closure, so one
compilation serves every value of the world's params (`scenes.base.jit_over_params`,
the evaluation harness, the sweep's batches). With Python-float params closed over,
XLA folds what the step derives from them (`tick / substeps`, the focal length, ...)
and the products of those constants; traced, it would compute them in float32 at run
time and trajectories would drift by ulps. `prepare_soccer` therefore folds them once
on the host (`SoccerConstants`, in `derived`), the way XLA does, and the scene reads
them from there: traced prepared params give the bits the closed-over ones give.
"""

from __future__ import annotations

import numpy as np

from sensorseg_jax.pytree import derived, is_concrete, pytree_dataclass, static

PRIMITIVE_SETS = ("pws8", "pws9")


class ParamError(ValueError):
    """A parameter is out of range; the message names the field and value."""


@pytree_dataclass
class CameraParams:
    """Pinhole camera at the robot centre, horizontal, no tilt (paper Fig. 5)."""

    image_width: float = 512.0  # px, origin at the image centre
    image_height: float = 480.0  # px
    fov_deg: float = 36.0  # horizontal visual angle
    height: float = 0.10  # m above the floor: our pick, the paper gives none
    near: float = 0.01  # m: points closer along the axis are not imaged

    @property
    def focal_px(self):
        """f so that the horizontal half-angle maps to half the image width (~788 px)."""
        import jax.numpy as jnp

        return 0.5 * self.image_width / jnp.tan(jnp.deg2rad(0.5 * self.fov_deg))


def widened(camera: CameraParams, fov_deg: float) -> CameraParams:
    """`camera` with a horizontal view angle of `fov_deg`, its focal length kept (a wider image).

    The image width becomes image_width * tan(fov_deg / 2) / tan(camera.fov_deg / 2), the height
    stays, so focal_px stays and every feature keeps its scale: an object inside both views has
    the same x1..x5 in both. For the paper's 36 deg, 512 px camera: 512 tan(fov_deg / 2) / tan(18 deg).
    The camera's own angle gives it back unchanged (the wide-view test, issue 22).
    """
    if isinstance(fov_deg, (bool, np.bool_)) or not isinstance(
        fov_deg, (int, float, np.integer, np.floating)
    ):
        raise ParamError(f"fov_deg={fov_deg!r} must be a number of degrees in (0, 180)")
    if not (np.isfinite(fov_deg) and 0 < fov_deg < 180):
        raise ParamError(f"fov_deg={fov_deg!r} must be in (0, 180)")
    fov_deg = float(fov_deg)
    if fov_deg == float(camera.fov_deg):
        return camera
    scale = np.tan(np.deg2rad(0.5 * fov_deg)) / np.tan(np.deg2rad(0.5 * float(camera.fov_deg)))
    return camera.replace(image_width=float(camera.image_width) * float(scale), fov_deg=fov_deg)


@pytree_dataclass
class SoccerParams:
    """Simulation II (the `paper` scene). Lengths in m, times in s, speeds in m/s."""

    field_size: float = 3.0  # square field, centred at the origin
    goal_width: float = 0.9  # posts at x = +-width/2 on the top line y = size/2
    goal_height: float = 0.23
    robot_width: float = 0.31
    robot_length: float = 0.45
    max_speed: float = 1.1  # wheel (and translation) speed limit
    max_turn_rate: float = 4.8  # rad/s with the wheels opposite at max_speed
    ball_diameter: float = 0.09
    ball_decay: float = 0.8  # ball speed x ball_decay per ball_decay_period ("viscous friction")
    # Open reading (docs/readings.md, "ball friction"): the paper gives the factor 0.8 but no
    # unit. 0.033 = per tick (a kicked ball stops within ~0.36 m), 1.0 = per second.
    ball_decay_period: float = 0.033  # s over which the ball's speed is multiplied by ball_decay
    ball_restitution: float = 1.0  # 1: elastic bounce off the (infinitely heavy) robot
    tick: float = 0.033  # one action primitive = one image frame
    # Observation lags the world by this many ticks (0 or 1). Static: traced, its select over
    # the world made XLA recompute the step inside the camera's fusions (9.6x CPU per tick).
    image_delay_ticks: int = static(1)
    motor_lag: float = 0.1  # s, first-order time constant of wheel speed
    trial_ticks: int = 500  # a trial that has not scored by then is a time-out
    start_margin: float = 0.1  # m between starts (ball, robot centre) and the field edge
    camera: CameraParams = CameraParams()
    substeps: int = static(2)  # integration substeps per tick (ball moves <4 cm each)
    primitive_set: str = static("pws8")  # pws8: 3x3 motor pairs without (stop, stop)
    # Open reading (docs/readings.md, "field boundary"): False = an open field, leaving it ends
    # the trial (ball out / robot out); True = walls on the four sides (the goal mouth open):
    # the ball bounces off them elastically, the robot's centre is held inside, and a trial
    # ends only by a goal or a time-out.
    walls: bool = static(False)
    # The constants the step and the camera derive from these params, folded once on the host
    # (`prepare_soccer`) so that traced params give what Python-float params give, bit for bit.
    derived: "SoccerConstants | None" = derived()

    @property
    def wheel_base(self):
        """Effective wheel separation W: opposite wheels at max_speed turn at max_turn_rate."""
        return 2.0 * self.max_speed / self.max_turn_rate

    def validate(self) -> "SoccerParams":
        positive = (
            "field_size",
            "goal_width",
            "goal_height",
            "robot_width",
            "robot_length",
            "max_speed",
            "max_turn_rate",
            "ball_diameter",
            "tick",
            "motor_lag",
            "ball_decay_period",
        )
        for name in positive:
            _check(name, getattr(self, name), lambda v: v > 0, "must be > 0")
        _check("ball_decay", self.ball_decay, lambda v: 0 <= v <= 1, "must be in [0, 1]")
        _check(
            "ball_restitution", self.ball_restitution, lambda v: 0 <= v <= 1, "must be in [0, 1]"
        )
        _check("image_delay_ticks", self.image_delay_ticks, lambda v: v in (0, 1), "must be 0 or 1")
        _check("trial_ticks", self.trial_ticks, lambda v: v >= 1, "must be >= 1")
        _check("start_margin", self.start_margin, lambda v: v >= 0, "must be >= 0")
        if all(map(is_concrete, (self.field_size, self.robot_length, self.robot_width))):
            robot = float(np.hypot(np.max(self.robot_length), np.max(self.robot_width)))
            if np.min(self.field_size) <= robot + 2 * np.max(self.start_margin):
                raise ParamError(
                    f"field_size={self.field_size} is too small for a robot of diagonal "
                    f"{robot:.3f} m with start_margin={self.start_margin}"
                )
            if np.max(self.goal_width) >= np.min(self.field_size):
                raise ParamError(
                    f"goal_width={self.goal_width} must be < field_size={self.field_size}"
                )
        if self.substeps < 1:
            raise ParamError(f"substeps={self.substeps} must be >= 1")
        if all(map(is_concrete, (self.max_turn_rate, self.tick))):
            # The step turns the heading's cos / sin by series exact up to 1 rad per substep.
            turn = float(np.max(self.max_turn_rate) * np.max(self.tick)) / self.substeps
            if turn > 1.0:
                raise ParamError(
                    f"max_turn_rate * tick / substeps = {turn:.3f} rad per substep must be <= 1 "
                    f"(max_turn_rate={self.max_turn_rate}, tick={self.tick}, "
                    f"substeps={self.substeps}): raise substeps"
                )
        if not isinstance(self.walls, (bool, np.bool_)):
            raise ParamError(f"walls={self.walls!r} must be True or False")
        if self.primitive_set not in PRIMITIVE_SETS:
            raise ParamError(
                f"unknown primitive_set={self.primitive_set!r}; known: {PRIMITIVE_SETS}"
            )
        cam = self.camera
        for name in ("image_width", "image_height", "near"):
            _check(f"camera.{name}", getattr(cam, name), lambda v: v > 0, "must be > 0")
        _check("camera.fov_deg", cam.fov_deg, lambda v: 0 < v < 180, "must be in (0, 180)")
        _check("camera.height", cam.height, lambda v: v >= 0, "must be >= 0")
        return self


@pytree_dataclass
class ViewConstants:
    """What the camera model derives from the params alone (`sensing.camera`)."""

    focal: float  # px
    half_width: float  # px, half the image
    half_height: float
    tan_half: float  # tan of the horizontal half-angle
    near: float  # m
    ball_v: float  # focal * (ball radius - camera height): the ball centre's image v times depth
    ball_r: float  # focal * ball radius: its image radius times depth
    goal_top: float  # focal * (goal height - camera height)
    goal_bottom: float  # focal * (0 - camera height)
    posts: np.ndarray  # f32[2, 2] goal posts (x, y)
    goal_centre: np.ndarray  # f32[2]


@pytree_dataclass
class SoccerConstants:
    """What the paper scene's step, reset and camera derive from `SoccerParams` alone."""

    dt: float  # s per substep
    lag: float  # wheel-speed lag factor per substep
    inv_wheel_base: float  # 1 / m: XLA divides by a constant as a product with its float32 inverse
    # Products as XLA folds (x * a) * b into x * (a * b) for constants a, b:
    half_dt: float  # 0.5 * dt: (wl + wr) * half_dt = v * dt
    turn_per_speed: float  # inv_wheel_base * dt: (wr - wl) * turn_per_speed = omega * dt
    half_turn_per_speed: float  # (inv_wheel_base * 0.5) * dt
    ball_decay_step: float  # ball speed factor per substep
    half_field: float
    half_goal: float  # half the goal width
    half_length: float  # half the robot's length / width
    half_width: float
    ball_radius: float
    push: float  # 1 + restitution
    wall_limit: float  # the ball centre's reach inside walls
    wall_room: float  # the robot centre's reach inside walls
    robot_room: float  # start box half-widths
    ball_room: float
    clearance: float  # a start's ball-robot gap
    view: ViewConstants
    wide_view: ViewConstants | None = None  # the camera widened to 179 deg (`dead_reckoned`)


def view_constants(params: "SoccerParams", camera: CameraParams | None = None) -> ViewConstants:
    """The camera's constants for `params` (through `camera` when given), computed as the
    projection always has: Python arithmetic on Python floats, XLA's fold for the focal length."""
    import jax.numpy as jnp

    cam = params.camera if camera is None else camera
    f = cam.focal_px
    radius = 0.5 * params.ball_diameter
    half_w, half_h = 0.5 * cam.image_width, 0.5 * cam.image_height
    y_line = 0.5 * params.field_size
    return ViewConstants(
        focal=f,
        half_width=half_w,
        half_height=half_h,
        tan_half=half_w / f,
        near=cam.near,
        ball_v=f * (radius - cam.height),
        ball_r=f * radius,
        goal_top=f * (params.goal_height - cam.height),
        goal_bottom=f * (0.0 - cam.height),
        posts=jnp.array([[-0.5, 0.0], [0.5, 0.0]]) * params.goal_width
        + jnp.array([0.0, 1.0]) * y_line,
        goal_centre=jnp.array([0.0, y_line]),
    )


def derive_soccer(params: "SoccerParams", wide_view: bool = False) -> SoccerConstants:
    """Every constant the paper scene derives from `params` (`soccer_constants`)."""
    import jax.numpy as jnp

    dt = params.tick / params.substeps
    f32_dt = jnp.float32(dt)
    inv_wheel_base = jnp.float32(1.0) / jnp.float32(params.wheel_base)
    half = 0.5 * params.field_size
    wide = None
    if wide_view:
        wide = view_constants(
            params, widened(getattr(params, "observed_camera", params.camera), 179.0)
        )
    return SoccerConstants(
        dt=dt,
        lag=jnp.exp(-dt / params.motor_lag),
        inv_wheel_base=inv_wheel_base,
        half_dt=jnp.float32(0.5) * f32_dt,
        turn_per_speed=inv_wheel_base * f32_dt,
        half_turn_per_speed=(inv_wheel_base * jnp.float32(0.5)) * f32_dt,
        ball_decay_step=params.ball_decay ** (dt / params.ball_decay_period),
        half_field=half,
        half_goal=0.5 * params.goal_width,
        half_length=0.5 * params.robot_length,
        half_width=0.5 * params.robot_width,
        ball_radius=0.5 * params.ball_diameter,
        push=1.0 + params.ball_restitution,
        wall_limit=half - 0.5 * params.ball_diameter,
        wall_room=half - 0.5 * params.robot_width,
        robot_room=half - params.start_margin - 0.5 * params.robot_length,
        ball_room=half - params.start_margin,
        clearance=0.5 * params.ball_diameter + 0.01,
        view=view_constants(params),
        wide_view=wide,
    )


def soccer_constants(params: "SoccerParams") -> SoccerConstants:
    """The prepared constants (`prepare_soccer`), or derived here from the params as given."""
    return params.derived if params.derived is not None else derive_soccer(params)


_PREPARED: dict = {}


def prepare_soccer(params: "SoccerParams") -> "SoccerParams":
    """`params` with its constants folded on the host (`derived`), from concrete values.

    A jitted function that takes these params as a traced argument computes exactly what it
    computes with the same params closed over as Python floats: the constants are the same
    float32 numbers either way. Idempotent; cached per params value.
    """
    import jax

    leaves = jax.tree.leaves(params)
    if params.derived is not None or not all(map(is_concrete, leaves)):
        return params  # prepared already, or traced: derived where used
    if any(np.ndim(x) for x in leaves):
        raise ParamError(
            "prepare_soccer takes one params point (scalar leaves): prepare each point, then stack"
        )
    try:
        hash(params)
        cached = _PREPARED.get(params)
    except TypeError:
        cached = None
    if cached is None:
        cached = jax.device_get(jax.jit(lambda: derive_soccer(params, wide_view=True))())
        cached = jax.tree.map(lambda a: np.asarray(a, np.float32), cached)
        try:
            _PREPARED[params] = cached
        except TypeError:
            pass
    return params.replace(derived=cached)


@pytree_dataclass
class GridParams:
    """Simulation I: a size x size world, goal circle at the centre, 4 unit moves."""

    size: float = 100.0
    goal_radius: float = 5.0
    step: float = 1.0
    trial_ticks: int = 1000

    def validate(self) -> "GridParams":
        for name in ("size", "goal_radius", "step"):
            _check(name, getattr(self, name), lambda v: v > 0, "must be > 0")
        _check("trial_ticks", self.trial_ticks, lambda v: v >= 1, "must be >= 1")
        if all(map(is_concrete, (self.size, self.goal_radius))):
            if 2 * np.max(self.goal_radius) >= np.min(self.size):
                raise ParamError(
                    f"goal_radius={self.goal_radius} must be < size/2={np.min(self.size) / 2}"
                )
        return self


def check_batch_size(name: str, value: int) -> int:
    """Batch sizes and counts must be positive Python ints."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
        raise ParamError(f"{name}={value!r} must be a positive integer")
    return int(value)


def _check(name, value, ok, why):
    """Raise ParamError if any concrete entry of `value` fails `ok`."""
    if value is None or not is_concrete(value):
        return
    arr = np.asarray(value)
    if not np.all(np.vectorize(ok, otypes=[bool])(arr)) or not np.all(np.isfinite(arr)):
        raise ParamError(f"{name}={value!r} {why}")


__all__ = [
    "CameraParams",
    "SoccerConstants",
    "ViewConstants",
    "derive_soccer",
    "prepare_soccer",
    "soccer_constants",
    "view_constants",
    "widened",
    "SoccerParams",
    "GridParams",
    "ParamError",
    "PRIMITIVE_SETS",
    "check_batch_size",
]
