<!--
  4-DoF reaching arm for envs/arm_reach.py (MJX).

  Kinematic chain (all lengths in metres, base frame = world frame):
    base_yaw        hinge about z at the base (0, 0, 0)
    shoulder_pitch  hinge about y at (0, 0, 0.12)      upper arm 0.30 long
    elbow_pitch     hinge about y, 0.30 up the upper arm, forearm 0.25 long
    wrist_pitch     hinge about y, 0.25 up the forearm,  hand    0.10 long
  Fingertip site "ee" sits at the end of the hand: total reach from the
  shoulder is 0.65 m.  With all pitch joints at 0 the arm points straight up;
  positive pitch tilts the link towards +x (forward, over the table).

  Physics choices:
    * Gravity is off: the arm is treated as gravity-compensated, so the
      position actuators have no steady-state sag and a joint target maps to a
      fixed pose.
    * All constraints (contacts and joint limits) are disabled, so no
      constraint solver runs and MJX steps fast.  The position actuators'
      ctrlrange equals each joint's range, so the targets keep the joints
      inside it (apart from small transient overshoot).
    * Large armature dominates the link inertia so that every joint behaves
      like a near-critically-damped second-order system with similar
      response time (~0.3-0.5 s to settle) and Euler integration is stable at
      the 0.02 s timestep.
  The goal is a mocap body (no geoms, only a visual site) whose position lives
  in mjx.Data.mocap_pos; it never interacts with the arm.
-->
<mujoco model="arm_reach">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.02" gravity="0 0 0" integrator="Euler">
    <flag contact="disable" constraint="disable"/>
  </option>

  <default>
    <joint type="hinge" axis="0 1 0" armature="0.1" damping="4.0"/>
    <geom type="capsule" contype="0" conaffinity="0" density="1000" rgba="0.7 0.7 0.75 1"/>
    <position kp="20"/>
    <site group="3"/>
  </default>

  <worldbody>
    <light pos="0 0 2" dir="0 0 -1"/>
    <!-- table top at z = 0 -->
    <geom name="table" type="plane" size="1 1 0.05" rgba="0.55 0.45 0.35 1"/>

    <body name="base" pos="0 0 0">
      <joint name="base_yaw" axis="0 0 1" range="-1.3 1.3"/>
      <geom name="base_col" type="cylinder" fromto="0 0 0 0 0 0.12" size="0.05"/>

      <body name="upper_arm" pos="0 0 0.12">
        <joint name="shoulder_pitch" range="-0.7 1.3"/>
        <geom name="upper_arm" fromto="0 0 0 0 0 0.30" size="0.035"/>

        <body name="forearm" pos="0 0 0.30">
          <joint name="elbow_pitch" range="0.5 2.9"/>
          <geom name="forearm" fromto="0 0 0 0 0 0.25" size="0.03"/>

          <body name="hand" pos="0 0 0.25">
            <joint name="wrist_pitch" range="-0.6 1.8"/>
            <geom name="hand" fromto="0 0 0 0 0 0.10" size="0.025"/>
            <site name="ee" pos="0 0 0.10" size="0.01" group="2" rgba="1 0.2 0.2 1"/>
          </body>
        </body>
      </body>
    </body>

    <!-- goal marker: mocap body, position set per reset -->
    <body name="goal" mocap="true" pos="0.35 0 0.2">
      <site name="goal" type="sphere" size="0.02" group="2" rgba="0.2 0.9 0.2 0.6"/>
    </body>
  </worldbody>

  <actuator>
    <position name="base_yaw" joint="base_yaw" ctrlrange="-1.3 1.3"/>
    <position name="shoulder_pitch" joint="shoulder_pitch" ctrlrange="-0.7 1.3"/>
    <position name="elbow_pitch" joint="elbow_pitch" ctrlrange="0.5 2.9"/>
    <position name="wrist_pitch" joint="wrist_pitch" ctrlrange="-0.6 1.8"/>
  </actuator>
</mujoco>
