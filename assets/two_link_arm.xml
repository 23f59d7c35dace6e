<!--
  The two-link arm of Shen & Jin (2024), Section 4.

  Point masses at the link tips (m_a = 1 kg, m_b = 0.5 kg, l_a = l_b = 0.5 m),
  hinge axes along +y so the arm moves in the vertical x-z plane, q = 0 hanging
  straight down.  MuJoCo needs a positive inertia on every body; 1e-12 kg m^2 on
  all three axes is the only difference from the analytic point-mass model (the
  test suite checks M and the bias C(q, qd) qd + G(q) agree to 1e-9).

  No joint damping, armature, friction or contacts.  The links are drawn as
  massless capsules.  Torques enter through unlimited motors (gear 1), set once
  per step so they are held over the step (zero-order hold), as a digital PD
  controller would; MuJoCo's <position> actuator would instead re-evaluate PD
  inside every RK4 stage.

  Gravity is set from the config (sim.gravity) at load time; the value below is
  the paper's.
-->
<mujoco model="two_link_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <joint type="hinge" axis="0 1 0" damping="0" armature="0" frictionloss="0"/>
    <geom type="capsule" size="0.015" mass="0" contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <light pos="0 -2 2" dir="0 1 -1"/>
    <body name="link_a" pos="0 0 0">
      <joint name="a"/>
      <inertial pos="0 0 -0.5" mass="1" diaginertia="1e-12 1e-12 1e-12"/>
      <geom name="rod_a" fromto="0 0 0 0 0 -0.5" rgba="0.3 0.5 0.8 1"/>
      <body name="link_b" pos="0 0 -0.5">
        <joint name="b"/>
        <inertial pos="0 0 -0.5" mass="0.5" diaginertia="1e-12 1e-12 1e-12"/>
        <geom name="rod_b" fromto="0 0 0 0 0 -0.5" rgba="0.8 0.5 0.3 1"/>
        <site name="tip" pos="0 0 -0.5"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="tau_a" joint="a" gear="1"/>
    <motor name="tau_b" joint="b" gear="1"/>
  </actuator>
</mujoco>
