<!--
  A seven-joint spatial arm written for telerecon: shoulder yaw, pitch and
  roll, elbow pitch, wrist roll, pitch and roll, hanging down at q = 0.
  Links are rods with explicit inertials (about 3.5 kg in all), joint limits,
  a rotor inertia (armature) on every joint so the roll joints keep a usable
  inertia when the arm is straight, unlimited motors, no damping or friction.
-->
<mujoco model="arm7">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <joint type="hinge" range="-2.6 2.6" armature="0.02" damping="0"/>
    <geom type="capsule" size="0.025" mass="0" contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <light pos="0 -2 2" dir="0 1 -1"/>
    <body name="shoulder">
      <joint name="shoulder_yaw" axis="0 0 1"/>
      <inertial pos="0 0 -0.05" mass="0.5" diaginertia="0.0005 0.0005 0.0003"/>
      <geom fromto="0 0 0 0 0 -0.1" rgba="0.5 0.5 0.5 1"/>
      <body name="upper_arm" pos="0 0 -0.1">
        <joint name="shoulder_pitch" axis="0 1 0"/>
        <inertial pos="0 0 -0.175" mass="1.5" diaginertia="0.0156 0.0156 0.0007"/>
        <geom fromto="0 0 0 0 0 -0.35" rgba="0.3 0.5 0.8 1"/>
        <body name="upper_arm_roll" pos="0 0 -0.35">
          <joint name="shoulder_roll" axis="0 0 1"/>
          <inertial pos="0 0 -0.025" mass="0.3" diaginertia="0.0001 0.0001 0.0001"/>
          <geom fromto="0 0 0 0 0 -0.05" rgba="0.5 0.5 0.5 1"/>
          <body name="forearm" pos="0 0 -0.05">
            <joint name="elbow" axis="0 1 0"/>
            <inertial pos="0 0 -0.15" mass="0.8" diaginertia="0.0062 0.0062 0.0003"/>
            <geom fromto="0 0 0 0 0 -0.3" rgba="0.8 0.5 0.3 1"/>
            <body name="wrist" pos="0 0 -0.3">
              <joint name="wrist_roll" axis="0 0 1"/>
              <inertial pos="0 0 -0.025" mass="0.2" diaginertia="0.0001 0.0001 0.0001"/>
              <geom fromto="0 0 0 0 0 -0.05" rgba="0.5 0.5 0.5 1"/>
              <body name="hand" pos="0 0 -0.05">
                <joint name="wrist_pitch" axis="0 1 0"/>
                <inertial pos="0 0 -0.05" mass="0.15" diaginertia="0.0002 0.0002 0.0001"/>
                <geom fromto="0 0 0 0 0 -0.1" rgba="0.4 0.7 0.4 1"/>
                <body name="flange" pos="0 0 -0.1">
                  <joint name="flange_roll" axis="0 0 1"/>
                  <inertial pos="0 0 -0.02" mass="0.05" diaginertia="0.00002 0.00002 0.00002"/>
                  <geom fromto="0 0 0 0 0 -0.04" rgba="0.9 0.9 0.2 1"/>
                  <site name="tip" pos="0 0 -0.04"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="shoulder_yaw"/>
    <motor joint="shoulder_pitch"/>
    <motor joint="shoulder_roll"/>
    <motor joint="elbow"/>
    <motor joint="wrist_roll"/>
    <motor joint="wrist_pitch"/>
    <motor joint="flange_roll"/>
  </actuator>
</mujoco>
