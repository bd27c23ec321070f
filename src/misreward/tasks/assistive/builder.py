"""MJCF of the assistive scenes, built from MuJoCo primitives (nothing is loaded from disk or net).

World frame = robot base frame: the arm's base sits at the origin with identity orientation, so
every position feature is in the robot base frame as in assistive-gym.

Collision groups (contype / conaffinity bits) keep the contacts to the ones the rewards read:
the arm and tool touch the human and the food, food touches everything, nothing else collides
(no arm self-collision, the arm passes through the chair and floor).
"""

from __future__ import annotations

from dataclasses import dataclass

HUMAN, ROBOT, TOOL, FOOD, ENV = 1, 2, 4, 8, 16
AFFINITY = {HUMAN: ROBOT | TOOL | FOOD, ROBOT: HUMAN | FOOD, TOOL: HUMAN | FOOD,
            FOOD: HUMAN | ROBOT | TOOL | FOOD | ENV, ENV: FOOD}
PREFIX = {"human_": HUMAN, "robot_": ROBOT, "tool_": TOOL, "food_": FOOD, "env_": ENV}


def col(group: int) -> str:
    return f'contype="{group}" conaffinity="{AFFINITY[group]}"'


@dataclass(frozen=True)
class ArmGeometry:
    """A 7-DOF arm, zero pose pointing along +x: joint axes z, y, x, y, x, y, x (yaw, shoulder
    pitch, upper-arm roll, elbow pitch, forearm roll, wrist pitch, wrist roll)."""

    column: float  # base column height (shoulder height)
    upper: float
    fore: float
    wrist: float
    radius: float
    rgba: str


SAWYER = ArmGeometry(column=0.3, upper=0.4, fore=0.35, wrist=0.08, radius=0.045, rgba="0.75 0.1 0.1 1")
JACO = ArmGeometry(column=0.25, upper=0.41, fore=0.32, wrist=0.09, radius=0.038, rgba="0.2 0.2 0.22 1")
PITCH_RANGE, ROLL_RANGE = 2.6, 3.1  # joint limits (rad); yaw uses ROLL_RANGE


def arm_xml(g: ArmGeometry, tool: str, damping: float = 40.0) -> str:
    """Nested arm bodies ending in the tool's bodies; every body compensates its own gravity."""
    r, c = g.radius, col(ROBOT)
    geom = f'{c} rgba="{g.rgba}"'
    joint = f'type="hinge" limited="true" damping="{damping}" armature="0.1"'

    def j(i, axis, rng):
        return f'<joint name="robot_j{i}" axis="{axis}" range="{-rng} {rng}" {joint}/>'

    return f"""
    <body name="robot_base" pos="0 0 0" gravcomp="1">
      {j(0, "0 0 1", ROLL_RANGE)}
      <geom name="robot_column" type="cylinder" fromto="0 0 -0.1 0 0 {g.column}" size="{r * 1.4}" {geom}/>
      <body name="robot_l1" pos="0 0 {g.column}" gravcomp="1">
        {j(1, "0 1 0", PITCH_RANGE)}
        <geom name="robot_shoulder" type="sphere" size="{r * 1.3}" {geom}/>
        <body name="robot_l2" gravcomp="1">
          {j(2, "1 0 0", ROLL_RANGE)}
          <geom name="robot_upper" type="capsule" fromto="0 0 0 {g.upper} 0 0" size="{r}" {geom}/>
          <body name="robot_l3" pos="{g.upper} 0 0" gravcomp="1">
            {j(3, "0 1 0", PITCH_RANGE)}
            <geom name="robot_elbow" type="sphere" size="{r * 1.15}" {c} rgba="0.85 0.85 0.85 1"/>
            <body name="robot_l4" gravcomp="1">
              {j(4, "1 0 0", ROLL_RANGE)}
              <geom name="robot_fore" type="capsule" fromto="0 0 0 {g.fore} 0 0" size="{r * 0.85}" {geom}/>
              <body name="robot_l5" pos="{g.fore} 0 0" gravcomp="1">
                {j(5, "0 1 0", PITCH_RANGE)}
                <geom name="robot_wristball" type="sphere" size="{r * 0.9}" {c} rgba="0.85 0.85 0.85 1"/>
                <body name="robot_l6" gravcomp="1">
                  {j(6, "1 0 0", ROLL_RANGE)}
                  <geom name="robot_wrist" type="cylinder" fromto="0 0 0 {g.wrist} 0 0" size="{r * 0.7}" {geom}/>
                  <body name="tool_mount" pos="{g.wrist} 0 0" gravcomp="1">
                    {tool}
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>"""


def actuators_xml(kp: float = 400.0) -> str:
    # position servos: ctrl is the joint position target (the action changes it)
    return "\n".join(f'<position name="robot_a{i}" joint="robot_j{i}" kp="{kp}" ctrlrange="{-ROLL_RANGE if i in (0, 2, 4, 6) else -PITCH_RANGE} '
                     f'{ROLL_RANGE if i in (0, 2, 4, 6) else PITCH_RANGE}"/>' for i in range(7))


# -- tools ---------------------------------------------------------------------------------------
SPOON_BOWL = (0.03, 0.018)  # inner half length / half width of the bowl (m)
SPOON_WALL = 0.012  # wall height: taller than a food sphere's diameter


def spoon_xml() -> str:
    """Handle along +x, then a flat-bottomed bowl with low walls; frame ``tool_spoon`` = centre of
    the bowl's floor, z up in the zero pose."""
    hx, hy = SPOON_BOWL
    h, t = SPOON_WALL, 0.002
    c = f'{col(TOOL)} rgba="0.8 0.8 0.85 1"'
    return f"""
    <geom name="tool_handle" type="capsule" fromto="0 0 0 0.1 0 0" size="0.007" {c}/>
    <body name="tool_spoon" pos="{0.1 + hx + t} 0 0" gravcomp="1">
      <geom name="tool_floor" type="box" pos="0 0 {-t}" size="{hx + t} {hy + t} {t}" {c}/>
      <geom name="tool_wall_l" type="box" pos="0 {hy + t / 2} {h / 2}" size="{hx + t} {t / 2} {h / 2}" {c}/>
      <geom name="tool_wall_r" type="box" pos="0 {-hy - t / 2} {h / 2}" size="{hx + t} {t / 2} {h / 2}" {c}/>
      <geom name="tool_wall_f" type="box" pos="{hx + t / 2} 0 {h / 2}" size="{t / 2} {hy} {h / 2}" {c}/>
      <geom name="tool_wall_b" type="box" pos="{-hx - t / 2} 0 {h / 2}" size="{t / 2} {hy} {h / 2}" {c}/>
    </body>"""


TIP_RADIUS = 0.01


def scratcher_xml() -> str:
    """Handle, thin shaft, and a tip sphere; frame ``tool_tip`` = the tip sphere's centre."""
    c = col(TOOL)
    return f"""
    <geom name="tool_handle" type="capsule" fromto="0 0 0 0.08 0 0" size="0.012" {c} rgba="0.1 0.3 0.8 1"/>
    <geom name="tool_shaft" type="capsule" fromto="0.08 0 0 0.2 0 0" size="0.005" {c} rgba="0.9 0.9 0.9 1"/>
    <body name="tool_tip" pos="{0.2 + TIP_RADIUS} 0 0" gravcomp="1">
      <geom name="tool_tipball" type="sphere" size="{TIP_RADIUS}" {c} rgba="1 0.6 0.1 1"/>
    </body>"""


# -- the human -----------------------------------------------------------------------------------
SKIN, CLOTH = "0.87 0.72 0.6 1", "0.3 0.45 0.65 1"
MOUTH_OFFSET = (0.11, 0.0, 0.03)  # head frame (x forward); assistive-gym's [0, -0.11, 0.03] (-y forward)
ARM = {"shoulder": (-0.01, -0.2, 0.42), "elbow": (0.02, -0.23, 0.15), "wrist": (0.3, -0.23, 0.17)}
UPPER_ARM_R, FOREARM_R = 0.048, 0.04


def human_xml(pos: tuple[float, float, float], yaw: float) -> str:
    """A static seated human (no joints: welded to the world) in a chair, facing +x of its own
    frame; ``human_head`` is a body so its pose can vary per episode; the right arm's shoulder,
    elbow and wrist are sites."""
    h, s = col(HUMAN), f'rgba="{SKIN}"'
    cl = f'rgba="{CLOTH}"'
    e = f'{col(ENV)} rgba="0.35 0.3 0.25 1"'
    sh, el, wr = ARM["shoulder"], ARM["elbow"], ARM["wrist"]

    def mirror(p):
        return f"{p[0]} {-p[1]} {p[2]}"

    def fmt(p):
        return f"{p[0]} {p[1]} {p[2]}"

    mx, my, mz = MOUTH_OFFSET
    return f"""
    <body name="human" pos="{fmt(pos)}" euler="0 0 {yaw}">
      <geom name="env_seat" type="box" pos="0.1 0 -0.06" size="0.26 0.26 0.03" {e}/>
      <geom name="env_back" type="box" pos="-0.2 0 0.3" size="0.03 0.26 0.33" {e}/>
      <geom name="human_pelvis" type="capsule" fromto="0 -0.1 0.06 0 0.1 0.06" size="0.09" {h} {cl}/>
      <geom name="human_torso" type="capsule" fromto="-0.03 0 0.12 -0.03 0 0.42" size="0.14" {h} {cl}/>
      <geom name="human_neck" type="capsule" fromto="-0.02 0 0.5 -0.01 0 0.58" size="0.045" {h} {s}/>
      <geom name="human_r_thigh" type="capsule" fromto="0.02 -0.1 0.05 0.42 -0.1 0.07" size="0.075" {h} {cl}/>
      <geom name="human_l_thigh" type="capsule" fromto="0.02 0.1 0.05 0.42 0.1 0.07" size="0.075" {h} {cl}/>
      <geom name="human_r_shin" type="capsule" fromto="0.45 -0.1 0.05 0.47 -0.1 -0.38" size="0.055" {h} {cl}/>
      <geom name="human_l_shin" type="capsule" fromto="0.45 0.1 0.05 0.47 0.1 -0.38" size="0.055" {h} {cl}/>
      <geom name="human_upperarm" type="capsule" fromto="{fmt(sh)} {fmt(el)}" size="{UPPER_ARM_R}" {h} {s}/>
      <geom name="human_forearm" type="capsule" fromto="{fmt(el)} {fmt(wr)}" size="{FOREARM_R}" {h} {s}/>
      <geom name="human_hand" type="ellipsoid" pos="{wr[0] + 0.07} {wr[1]} {wr[2]}" size="0.07 0.03 0.045" {h} {s}/>
      <geom name="human_l_upperarm" type="capsule" fromto="{mirror(sh)} {mirror(el)}" size="{UPPER_ARM_R}" {h} {s}/>
      <geom name="human_l_forearm" type="capsule" fromto="{mirror(el)} {mirror(wr)}" size="{FOREARM_R}" {h} {s}/>
      <site name="human_shoulder" pos="{fmt(sh)}" size="0.01" rgba="0 0 0 0"/>
      <site name="human_elbow" pos="{fmt(el)}" size="0.01" rgba="0 0 0 0"/>
      <site name="human_wrist" pos="{fmt(wr)}" size="0.01" rgba="0 0 0 0"/>
      <body name="human_head" pos="0 0 0.68">
        <geom name="human_skull" type="ellipsoid" size="0.08 0.075 0.1" {h} {s}/>
        <geom name="human_eye_l" type="sphere" pos="0.07 0.03 0.03" size="0.012" contype="0" conaffinity="0" rgba="0.1 0.1 0.1 1"/>
        <geom name="human_eye_r" type="sphere" pos="0.07 -0.03 0.03" size="0.012" contype="0" conaffinity="0" rgba="0.1 0.1 0.1 1"/>
        <site name="mouth" pos="{mx} {my} {mz}" size="0.008" rgba="0.8 0.1 0.2 0.8"/>
      </body>
    </body>"""


def scene_xml(name: str, body: str, actuators: str, timestep: float, extra_world: str = "") -> str:
    return f"""
<mujoco model="{name}">
  <compiler angle="radian"/>
  <option timestep="{timestep}" gravity="0 0 -9.81" integrator="implicitfast"/>
  <visual><global offwidth="640" offheight="640"/><quality shadowsize="2048"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.6 0.65" rgb2="0.45 0.5 0.55" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="6 6"/>
  </asset>
  <worldbody>
    <light pos="0.4 -0.6 2.0" dir="0 0.3 -1" diffuse="0.8 0.8 0.8"/>
    <light pos="-0.5 0.5 1.5" dir="0.3 -0.3 -1" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <geom name="env_floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="grid" {col(ENV)}/>
    {body}
    {extra_world}
  </worldbody>
  <actuator>
    {actuators}
  </actuator>
</mujoco>"""
