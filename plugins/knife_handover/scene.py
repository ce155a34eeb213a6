"""The knife-handover scene as an MJCF string (MuJoCo), and the names and dimensions the other modules use.

World frame (metres): the table top is the plane ``z = 0``; the robot works from the ``-x`` side and the person
stands at the ``+x`` side, so the hand reaches over the table's ``+x`` edge. ``+y`` completes a right-handed
frame (it is to the robot's left).

Bodies:

* ``knife``: a free body whose origin is the handle/blade junction. Its local ``+x`` axis points from the
  junction to the blade tip: the dark handle spans local ``x in [-HANDLE_LEN, 0]``, the light blade
  ``x in [0, BLADE_LEN]``. Resting flat, its origin is ``KNIFE_HALF_HEIGHT`` above the table top.
* ``ee``: the robot's end effector, a mocap body (the arm is not modelled). Its origin is the grasp point
  between the fingertips; the two fingers close along the local ``x`` axis, so a knife is grasped across its
  width when the knife's axis is along the gripper's local ``y``. Its geoms do not collide: a grasp is a weld
  (equality ``grasp``) switched on when the gripper closes around the knife's grasp point (see ``env.py``).
  It carries the wrist camera ``wrist``.
* ``hand``: the person's open hand and forearm, a mocap body (placed at each reset, not colliding) with the
  site ``palm``, the point a knife end is presented to.

Cameras: ``front`` (fixed, above the table's ``-y`` side looking across it, framing the knife's start region
and the handover; it sees the knife obliquely both lying along y and presented along x), ``wrist``
(on the gripper, looking down between the fingers) and ``overview`` (for ``env.render()``). Lights cast no
shadows: with shadows, one 64x64 offscreen frame on the CPU renderer (llvmpipe) costs ~40 ms instead of ~1.5 ms
(4x multisampling, kept because it gives the small knife sub-pixel edges, costs ~1 ms of that).
"""

from __future__ import annotations

TIMESTEP = 0.004                # physics step (s)
SUBSTEPS = 25                   # physics steps per control step: control at 10 Hz

HANDLE_LEN = 0.10
BLADE_LEN = 0.12
HANDLE_HALF_WIDTH = 0.013
HANDLE_HALF_HEIGHT = 0.010
BLADE_HALF_WIDTH = 0.017
BLADE_HALF_HEIGHT = 0.003
KNIFE_HALF_HEIGHT = HANDLE_HALF_HEIGHT  # the handle and blade bottoms are flush: the knife lies flat
#: the grasp point on the knife, in its local frame: on the handle, just behind the junction
GRASP_LOCAL_X = -0.015

FINGER_OPEN = 0.045             # finger position (m from the centre line) when open
FINGER_HELD = HANDLE_HALF_WIDTH  # finger position when closed on the knife's handle

FRONT_CAM_POS = (0.20, -0.52, 0.72)
FRONT_CAM_TARGET = (0.20, 0.0, 0.06)
WRIST_CAM_POS = (0.0, -0.04, 0.075)   # in the gripper frame

TABLE_X = (-0.35, 0.42)
TABLE_Y = (-0.35, 0.35)

HANDLE_RGBA = "0.16 0.09 0.05 1"
BLADE_RGBA = "0.88 0.90 0.94 1"
TABLE_RGBA = "0.45 0.62 0.45 1"
SKIN_RGBA = "0.90 0.68 0.55 1"
GRIPPER_RGBA = "0.25 0.35 0.80 1"


def _xyaxes_looking_at(pos, target, up=(0.0, 0.0, 1.0)) -> str:
    """The ``xyaxes`` attribute of a camera at ``pos`` looking at ``target`` (MuJoCo cameras look along -z)."""
    import numpy as np

    f = np.asarray(target, float) - np.asarray(pos, float)
    f /= np.linalg.norm(f)
    x = np.cross(f, np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    return " ".join(f"{v:.5f}" for v in (*x, *y))


def _options_and_visuals() -> str:
    """Compiler, physics options, offscreen buffer and lighting, the floor texture."""
    return f"""
  <compiler angle="radian"/>
  <option timestep="{TIMESTEP}" gravity="0 0 -9.81" integrator="implicitfast"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="0" offsamples="4"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.55 0.55 0.55" specular="0.1 0.1 0.1"/>
  </visual>
  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.32 0.32 0.34" rgb2="0.28 0.28 0.30"
             width="64" height="64"/>
    <material name="floor" texture="floor" texrepeat="6 6"/>
  </asset>"""


def _static_scene() -> str:
    """Light, floor, the table and the two fixed cameras."""
    tx0, tx1 = TABLE_X
    ty0, ty1 = TABLE_Y
    tcx, tcy = (tx0 + tx1) / 2, (ty0 + ty1) / 2
    thx, thy = (tx1 - tx0) / 2, (ty1 - ty0) / 2
    front = _xyaxes_looking_at(FRONT_CAM_POS, FRONT_CAM_TARGET)
    overview = _xyaxes_looking_at((-0.30, -0.75, 0.75), (0.15, 0.0, 0.05))
    return f"""
    <light pos="0.1 -0.2 1.5" dir="0 0.1 -1" diffuse="0.5 0.5 0.5" castshadow="false"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="floor"
          contype="0" conaffinity="0"/>
    <geom name="table" type="box" pos="{tcx} {tcy} -0.02" size="{thx} {thy} 0.02" rgba="{TABLE_RGBA}"
          friction="0.8 0.01 0.001"/>
    <camera name="front" pos="{' '.join(map(str, FRONT_CAM_POS))}" xyaxes="{front}" fovy="58"/>
    <camera name="overview" pos="-0.30 -0.75 0.75" xyaxes="{overview}" fovy="45"/>
"""


def _knife() -> str:
    """The free knife: handle and blade boxes, and the grasp site on the handle."""
    return f"""
    <body name="knife" pos="0 0 {KNIFE_HALF_HEIGHT}">
      <freejoint name="knife"/>
      <geom name="handle" type="box" pos="{-HANDLE_LEN / 2} 0 0"
            size="{HANDLE_LEN / 2} {HANDLE_HALF_WIDTH} {HANDLE_HALF_HEIGHT}" rgba="{HANDLE_RGBA}" mass="0.10"/>
      <geom name="blade" type="box" pos="{BLADE_LEN / 2} 0 {BLADE_HALF_HEIGHT - HANDLE_HALF_HEIGHT}"
            size="{BLADE_LEN / 2} {BLADE_HALF_WIDTH} {BLADE_HALF_HEIGHT}" rgba="{BLADE_RGBA}" mass="0.08"/>
      <site name="grasp_point" pos="{GRASP_LOCAL_X} 0 0" size="0.004" rgba="1 0 0 0"/>
    </body>
"""


def _gripper() -> str:
    """The robot's mocap gripper: palm, wrist link and camera, two slide fingers."""
    wrist = _xyaxes_looking_at(WRIST_CAM_POS, (0.0, 0.005, -0.02))
    return f"""
    <body name="ee" mocap="true" pos="-0.15 0 0.28">
      <geom name="palm" type="box" pos="0 0 0.085" size="0.06 0.018 0.012" rgba="{GRIPPER_RGBA}"
            contype="0" conaffinity="0" mass="0.1"/>
      <geom name="wrist_link" type="cylinder" pos="0 0 0.13" size="0.022 0.035" rgba="0.3 0.3 0.32 1"
            contype="0" conaffinity="0" mass="0.1"/>
      <camera name="wrist" pos="{' '.join(map(str, WRIST_CAM_POS))}" xyaxes="{wrist}" fovy="70"/>
      <site name="ee" pos="0 0 0" size="0.004" rgba="1 0 0 0"/>
      <body name="finger_l" pos="0 0 0">
        <joint name="finger_l" type="slide" axis="1 0 0" range="0 {FINGER_OPEN}" damping="2"/>
        <geom type="box" pos="0.006 0 0.04" size="0.006 0.012 0.035" rgba="0.2 0.2 0.22 1"
              contype="0" conaffinity="0" mass="0.02"/>
      </body>
      <body name="finger_r" pos="0 0 0">
        <joint name="finger_r" type="slide" axis="-1 0 0" range="0 {FINGER_OPEN}" damping="2"/>
        <geom type="box" pos="-0.006 0 0.04" size="0.006 0.012 0.035" rgba="0.2 0.2 0.22 1"
              contype="0" conaffinity="0" mass="0.02"/>
      </body>
    </body>
"""


def _hand() -> str:
    """The person's mocap hand (visual only): palm, thumb, fingers and forearm."""
    return f"""
    <body name="hand" mocap="true" pos="0.52 0 0.20">
      <site name="palm" pos="0 0 0" size="0.006" rgba="1 0 0 0"/>
      <geom name="hand_palm" type="ellipsoid" pos="0.035 0 0" size="0.045 0.040 0.014" rgba="{SKIN_RGBA}"
            contype="0" conaffinity="0"/>
      <geom name="thumb" type="capsule" fromto="0.03 0.035 0.0 0.0 0.065 0.01" size="0.009"
            rgba="{SKIN_RGBA}" contype="0" conaffinity="0"/>
      <geom name="fingers" type="box" pos="-0.015 0 0.0" size="0.025 0.036 0.010" rgba="{SKIN_RGBA}"
            contype="0" conaffinity="0"/>
      <geom name="forearm" type="capsule" fromto="0.07 0 0 0.30 0 0.10" size="0.03" rgba="0.30 0.45 0.70 1"
            contype="0" conaffinity="0"/>
    </body>
"""


def _grasp_and_fingers() -> str:
    """The weld that holds the knife in the gripper (switched on at grasp) and the finger position actuators."""
    return f"""
  <equality>
    <weld name="grasp" body1="ee" body2="knife" active="false" solref="0.01 1"/>
  </equality>
  <actuator>
    <position name="finger_l" joint="finger_l" kp="50" ctrlrange="0 {FINGER_OPEN}"/>
    <position name="finger_r" joint="finger_r" kp="50" ctrlrange="0 {FINGER_OPEN}"/>
  </actuator>"""


def build_mjcf() -> str:
    """The scene's MJCF (a string for ``mujoco.MjModel.from_xml_string``)."""
    return ('\n<mujoco model="knife_handover">' + _options_and_visuals() + "\n  <worldbody>" + _static_scene()
            + _knife() + _gripper() + _hand() + "  </worldbody>" + _grasp_and_fingers() + "\n</mujoco>\n")
