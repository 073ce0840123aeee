<!-- arm_push / arm_pick_place: the gripper arm, a free 5 cm cube and a goal marker (mocap). -->
<mujoco model="arm_box">
  <include file="arm_gripper.xml"/>
  <worldbody>
    <body name="object" pos="0 0 0.025">
      <freejoint name="object"/>
      <geom name="object" type="box" size="0.025 0.025 0.025" mass="0.05" rgba="0.85 0.3 0.2 1"/>
    </body>
    <body name="goal" mocap="true" pos="0 0.2 0.1">
      <site name="goal" type="sphere" size="0.02" group="2" rgba="0.2 0.9 0.2 0.5"/>
    </body>
  </worldbody>
  <contact>
    <pair geom1="object" geom2="table"/>
    <pair geom1="pad_left" geom2="object"/>
    <pair geom1="pad_right" geom2="object"/>
  </contact>
</mujoco>
