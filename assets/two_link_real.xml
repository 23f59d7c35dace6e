<!--
  The "real" two-link arm: assets/two_link_arm.xml (Shen & Jin (2024),
  Section 4; m_a = 1 kg, m_b = 0.5 kg, l_a = l_b = 0.5 m, point masses at the
  link tips) plus the joint losses the paper's model lacks.  Bodies, masses,
  inertias, joints (a, b: hinges about +y, in this order), motors and the option
  (timestep 0.001, RK4, contacts off) are two_link_arm.xml's; only these differ:

       hinge   damping       frictionloss (Coulomb)
               (N m s/rad)   (N m)
       a       0.5           0.20
       b       0.3           0.06

  (two_link_arm.xml: 0 and 0.)  The damping is 5 % and 3 % of the paper's
  kd = 10; the friction is about 2.5 % of the peak torque of each joint under
  the "hard" preset (8.3 N m on a, 2.4 N m on b, mostly holding the arm against
  gravity) and, over kp = 30, a dead band of 6.7 and 2 mrad.  No armature: the
  two-link arm's base parameters (local/adaptive.py, _two_link_truth) have no
  place for one on hinge b, and its inertias are unchanged, so they stay true.
-->
<mujoco model="two_link_real">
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
      <joint name="a" damping="0.5" frictionloss="0.2"/>
      <inertial pos="0 0 -0.5" mass="1" diaginertia="1e-12 1e-12 1e-12"/>
      <geom name="rod_a" fromto="0 0 0 0 0 -0.5" rgba="0.3 0.5 0.8 1"/>
      <body name="link_b" pos="0 0 -0.5">
        <joint name="b" damping="0.3" frictionloss="0.06"/>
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
