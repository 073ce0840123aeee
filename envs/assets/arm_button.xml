<!--
  arm_button_press (top-down): a housing (mocap body "fixture", placed per
  episode) with a spring-loaded button cap on a vertical slide joint.
  q_button in [-0.03, 0] (joint limit): 0 = up, -0.03 = fully pressed; the
  joint limit makes pulling the cap up impossible.  Cap top ("button_top")
  is 0.09 m above the table when up.  Only the pads collide with the cap.
-->
<mujoco model="arm_button">
  <include file="arm_gripper.xml"/>
  <worldbody>
    <body name="fixture" mocap="true" pos="0 0.1 0">
      <geom name="housing" type="box" pos="0 0 0.03" size="0.045 0.045 0.03" rgba="0.3 0.3 0.35 1"/>
      <body name="button" pos="0 0 0.06" gravcomp="1">
        <joint name="button" type="slide" axis="0 0 1" range="-0.03 0" stiffness="20" springref="0" damping="1"/>
        <geom name="button" type="box" pos="0 0 0.015" size="0.025 0.025 0.015" mass="0.02" rgba="0.9 0.15 0.15 1"/>
        <site name="button_top" pos="0 0 0.03" size="0.008" group="2"/>
      </body>
    </body>
  </worldbody>
  <contact>
    <pair geom1="pad_left" geom2="button"/>
    <pair geom1="pad_right" geom2="button"/>
  </contact>
</mujoco>
