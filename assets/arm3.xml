<!--
  A planar three-link arm in the vertical x-z plane, written for telerecon.
  Hinges about +y, q = 0 hanging straight down.  Each link is a rod with its
  mass at its middle (explicit inertials, so the nominal model can be scaled
  through MjSpec), joint limits of +-2.8 rad, a small rotor inertia
  (armature) on every joint, unlimited motors, no damping or friction.
-->
<mujoco model="arm3">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <joint type="hinge" axis="0 1 0" range="-2.8 2.8" armature="0.01" damping="0"/>
    <geom type="capsule" size="0.02" mass="0" contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <light pos="0 -2 2" dir="0 1 -1"/>
    <body name="link1">
      <joint name="j1"/>
      <inertial pos="0 0 -0.2" mass="1.0" diaginertia="0.0135 0.0135 0.0002"/>
      <geom fromto="0 0 0 0 0 -0.4" rgba="0.3 0.5 0.8 1"/>
      <body name="link2" pos="0 0 -0.4">
        <joint name="j2"/>
        <inertial pos="0 0 -0.175" mass="0.7" diaginertia="0.0072 0.0072 0.0001"/>
        <geom fromto="0 0 0 0 0 -0.35" rgba="0.8 0.5 0.3 1"/>
        <body name="link3" pos="0 0 -0.35">
          <joint name="j3"/>
          <inertial pos="0 0 -0.125" mass="0.4" diaginertia="0.0021 0.0021 0.0001"/>
          <geom fromto="0 0 0 0 0 -0.25" rgba="0.4 0.7 0.4 1"/>
          <site name="tip" pos="0 0 -0.25"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="j1"/>
    <motor joint="j2"/>
    <motor joint="j3"/>
  </actuator>
</mujoco>
