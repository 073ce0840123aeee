<!--
  arm_drawer_open: a cabinet (mocap body "fixture", placed per episode) with a
  drawer on a slide joint that opens towards the robot (-y).  q_drawer in
  [0, 0.2] m (joint limit) is the opening; sideways motion is impossible.
  A vertical bar handle 4 cm in front of the drawer face, 0.06 m above the
  table, is the only collidable part (vs the pads): pinch it and pull.
-->
<mujoco model="arm_drawer">
  <include file="arm_gripper.xml"/>
  <worldbody>
    <body name="fixture" mocap="true" pos="0 0.2 0">
      <geom name="cabinet" type="box" pos="0 0.02 0.06" size="0.11 0.1 0.06" rgba="0.45 0.3 0.2 1"/>
      <body name="drawer" pos="0 0 0.06">
        <joint name="drawer" type="slide" axis="0 -1 0" range="0 0.2" damping="2"/>
        <geom name="drawer" type="box" pos="0 -0.003 0" size="0.09 0.1 0.04" mass="0.3" rgba="0.6 0.45 0.3 1"/>
        <geom name="handle_post_top" type="capsule" fromto="0 -0.103 0.025 0 -0.14 0.025" size="0.005"/>
        <geom name="handle_post_bottom" type="capsule" fromto="0 -0.103 -0.025 0 -0.14 -0.025" size="0.005"/>
        <geom name="handle" type="capsule" fromto="0 -0.14 -0.025 0 -0.14 0.025" size="0.008" mass="0.02" rgba="0.8 0.8 0.8 1"/>
        <site name="handle" pos="0 -0.14 0" size="0.008" group="2"/>
      </body>
    </body>
  </worldbody>
  <contact>
    <pair geom1="pad_left" geom2="handle"/>
    <pair geom1="pad_right" geom2="handle"/>
  </contact>
</mujoco>
