<!--
  arm_door_open: a door on a vertical hinge (mocap body "fixture" = hinge
  axis, placed per episode).  The panel extends 0.2 m along +x from the
  hinge; q_door in [0, 1.6] rad (joint limit), positive swings the free edge
  towards the robot (-y).  A vertical bar handle 5 cm in front of the panel,
  0.17 m from the hinge, 0.08 m above the table, is the only collidable part
  (vs the pads): pinch it and pull it round the arc.
-->
<mujoco model="arm_door">
  <include file="arm_gripper.xml"/>
  <worldbody>
    <body name="fixture" mocap="true" pos="-0.1 0.2 0">
      <geom name="frame" type="capsule" fromto="-0.01 0.015 0 -0.01 0.015 0.17" size="0.012" rgba="0.3 0.3 0.35 1"/>
      <body name="door">
        <joint name="door" type="hinge" axis="0 0 -1" range="0 1.6" damping="0.05"/>
        <geom name="door" type="box" pos="0.1 0 0.085" size="0.1 0.01 0.08" mass="0.4" rgba="0.5 0.35 0.25 1"/>
        <geom name="handle_post_top" type="capsule" fromto="0.17 -0.01 0.105 0.17 -0.05 0.105" size="0.005"/>
        <geom name="handle_post_bottom" type="capsule" fromto="0.17 -0.01 0.055 0.17 -0.05 0.055" size="0.005"/>
        <geom name="handle" type="capsule" fromto="0.17 -0.05 0.055 0.17 -0.05 0.105" size="0.008" mass="0.02" rgba="0.8 0.8 0.8 1"/>
        <site name="handle" pos="0.17 -0.05 0.08" size="0.008" group="2"/>
      </body>
    </body>
  </worldbody>
  <contact>
    <pair geom1="pad_left" geom2="handle"/>
    <pair geom1="pad_right" geom2="handle"/>
  </contact>
</mujoco>
