<!--
  Shared robot for the arm manipulation suite (envs/arm_manip.py), included by
  every arm_*.xml scene.  A 3-axis Cartesian (gantry) arm with a parallel
  two-finger gripper:

    arm_x, arm_y, arm_z  slide joints (world x / y / z) carrying the hand; the
                         hand's tool-centre site "ee" sits at (q_x, q_y, q_z),
                         centred between the finger pads.
    finger_left/right    slide joints along -x / +x; q = 0 puts the pad
                         surfaces together at the ee, q > 0 opens.  Pad gap
                         (gripper opening) = q_left + q_right.

  Physics choices (MJX speed first):
    * Euler at 0.01 s with Newton, 4 iterations / 8 line-search iterations.
    * Every geom has contype = conaffinity = 0; collisions happen only in the
      explicit <pair>s each scene lists (pads vs object, object vs table).
      The hand, finger links and fixtures are visual only.
    * Gravity is on; every arm body has gravcomp="1", so the position servos
      carry no load and a target maps to a pose.
    * Arm servos kp 3500, joint damping 140 (implicit in Euler), effective
      mass ~1.4 kg (armature 1): critically damped at 50 rad/s, and with a
      target `ee + delta` renewed every env step the hand moves at
      kp/damping * delta = 25 delta per second (delta per 0.04 s env step).
    * Finger servos kp 800, the closed target q = -0.01 lies past contact so
      a grasp squeezes with ~14-20 N per pad; force limited to 20 N.  The
      finger armature (0.5) sets the effective mass of pad contacts: with
      MuJoCo's mass-scaled soft contacts, light fingers would sink ~7 mm into
      a handle under that force and let it slip.
  No joint limits on the arm / fingers (no limit constraint rows); the
  actuator ctrlranges keep the targets in the workspace.
-->
<mujoco>
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.01" iterations="4" ls_iterations="8" integrator="Euler"/>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <default>
    <geom contype="0" conaffinity="0" friction="1 0.005 0.0001" condim="3"/>
    <site group="3"/>
    <default class="arm_slide">
      <joint type="slide" armature="1" damping="140" limited="false"/>
      <position kp="3500"/>
    </default>
    <default class="finger">
      <joint type="slide" armature="0.5" damping="40" limited="false"/>
      <position kp="800" ctrlrange="-0.01 0.04" forcelimited="true" forcerange="-20 20"/>
    </default>
    <default class="visual">
      <geom rgba="0.75 0.75 0.8 1"/>
    </default>
    <default class="pad">
      <geom type="capsule" size="0.01 0.015" rgba="0.15 0.15 0.15 1" mass="0.05"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 -0.3 1.2" dir="0 0.3 -1" directional="true"/>
    <camera name="front" pos="0.6 -0.55 0.5" xyaxes="0.707 0.707 0 -0.331 0.331 0.883" fovy="50"/>
    <camera name="top" pos="0 0.05 1.1" xyaxes="1 0 0 0 1 0"/>
    <geom name="table" type="plane" size="0.6 0.6 0.02" rgba="0.55 0.45 0.35 1"/>

    <body name="arm_x" gravcomp="1">
      <joint name="arm_x" class="arm_slide" axis="1 0 0"/>
      <inertial pos="0 0 0" mass="0.01" diaginertia="1e-5 1e-5 1e-5"/>
      <body name="arm_y" gravcomp="1">
        <joint name="arm_y" class="arm_slide" axis="0 1 0"/>
        <inertial pos="0 0 0" mass="0.01" diaginertia="1e-5 1e-5 1e-5"/>
        <body name="hand" gravcomp="1">
          <joint name="arm_z" class="arm_slide" axis="0 0 1"/>
          <geom name="column" class="visual" type="capsule" fromto="0 0 0.06 0 0 0.8" size="0.02" mass="0.1"/>
          <geom name="palm" class="visual" type="box" pos="0 0 0.05" size="0.06 0.02 0.012" mass="0.2"/>
          <site name="ee" pos="0 0 0" size="0.008" group="2" rgba="1 0.2 0.2 1"/>
          <body name="finger_left" gravcomp="1">
            <joint name="finger_left" class="finger" axis="-1 0 0"/>
            <geom name="link_left" class="visual" type="box" pos="-0.012 0 0.03" size="0.004 0.008 0.018" mass="0.01"/>
            <geom name="pad_left" class="pad" pos="-0.01 0 0"/>
          </body>
          <body name="finger_right" gravcomp="1">
            <joint name="finger_right" class="finger" axis="1 0 0"/>
            <geom name="link_right" class="visual" type="box" pos="0.012 0 0.03" size="0.004 0.008 0.018" mass="0.01"/>
            <geom name="pad_right" class="pad" pos="0.01 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- ctrlrange = workspace of the ee site (m); z >= 0.025 keeps the pads above the table. -->
    <position name="arm_x" class="arm_slide" joint="arm_x" ctrlrange="-0.3 0.3"/>
    <position name="arm_y" class="arm_slide" joint="arm_y" ctrlrange="-0.3 0.35"/>
    <position name="arm_z" class="arm_slide" joint="arm_z" ctrlrange="0.025 0.35"/>
    <position name="finger_left" class="finger" joint="finger_left"/>
    <position name="finger_right" class="finger" joint="finger_right"/>
  </actuator>
</mujoco>
