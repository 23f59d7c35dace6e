<!--
  The "real" seven-joint arm: assets/arm7.xml (the nominal, the vendor's model)
  plus what a real arm has and that model lacks.  Every body, joint (name, type,
  axis, range, order), inertial, motor and the option (timestep 0.001, RK4,
  contacts off) are arm7.xml's; only these differ:

  1. A payload (a tool, body "payload"), welded to the last link "flange" (no
     joint): 0.35 kg, one tenth of the arm's 3.5 kg of moving links (9.1 % of
     the 3.85 kg total).  Its frame is the tool face (flange frame z = -0.04,
     the site "tip"); its centre of mass sits 0.04 m further along the tool
     axis and 0.03 m off it along x, i.e. at (0.03, 0, -0.08) in the flange
     frame.  Inertia about its centre: a solid cylinder of radius 0.03 m and
     length 0.08 m along the tool axis, diag(2.7e-4, 2.7e-4, 1.6e-4) kg m^2.

  2. Viscous damping, Coulomb friction (MuJoCo's frictionloss) and a rotor
     inertia (armature) per joint (arm7.xml: damping 0, frictionloss 0,
     armature 0.02 kg m^2 on every joint):

       joint           damping     frictionloss   armature
                       (N m s/rad) (N m)          (kg m^2)
       shoulder_yaw    0.30        0.10           0.040
       shoulder_pitch  0.50        0.25           0.050
       shoulder_roll   0.15        0.05           0.030
       elbow           0.25        0.12           0.035
       wrist_roll      0.03        0.02           0.025
       wrist_pitch     0.04        0.02           0.025
       flange_roll     0.015       0.005          0.024

     The damping is 5 % of the arm7_hard preset's kd on each joint; the
     friction is about 3 % of the peak torque each pitch joint holds against
     gravity (9.1 N m shoulder pitch, 4.2 N m elbow, 0.67 N m wrist pitch with
     the payload, arm7_hard's reference) and, over kp, a dead band of 2.5 to
     4 mrad at every joint under arm7_hard's gains.  The armature is a larger
     reflected rotor inertia than arm7.xml's, on every joint.
-->
<mujoco model="arm7_real">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <joint type="hinge" range="-2.6 2.6"/>
    <geom type="capsule" size="0.025" mass="0" contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <light pos="0 -2 2" dir="0 1 -1"/>
    <body name="shoulder">
      <joint name="shoulder_yaw" axis="0 0 1" damping="0.3" frictionloss="0.1" armature="0.04"/>
      <inertial pos="0 0 -0.05" mass="0.5" diaginertia="0.0005 0.0005 0.0003"/>
      <geom fromto="0 0 0 0 0 -0.1" rgba="0.5 0.5 0.5 1"/>
      <body name="upper_arm" pos="0 0 -0.1">
        <joint name="shoulder_pitch" axis="0 1 0" damping="0.5" frictionloss="0.25"
               armature="0.05"/>
        <inertial pos="0 0 -0.175" mass="1.5" diaginertia="0.0156 0.0156 0.0007"/>
        <geom fromto="0 0 0 0 0 -0.35" rgba="0.3 0.5 0.8 1"/>
        <body name="upper_arm_roll" pos="0 0 -0.35">
          <joint name="shoulder_roll" axis="0 0 1" damping="0.15" frictionloss="0.05"
                 armature="0.03"/>
          <inertial pos="0 0 -0.025" mass="0.3" diaginertia="0.0001 0.0001 0.0001"/>
          <geom fromto="0 0 0 0 0 -0.05" rgba="0.5 0.5 0.5 1"/>
          <body name="forearm" pos="0 0 -0.05">
            <joint name="elbow" axis="0 1 0" damping="0.25" frictionloss="0.12" armature="0.035"/>
            <inertial pos="0 0 -0.15" mass="0.8" diaginertia="0.0062 0.0062 0.0003"/>
            <geom fromto="0 0 0 0 0 -0.3" rgba="0.8 0.5 0.3 1"/>
            <body name="wrist" pos="0 0 -0.3">
              <joint name="wrist_roll" axis="0 0 1" damping="0.03" frictionloss="0.02"
                     armature="0.025"/>
              <inertial pos="0 0 -0.025" mass="0.2" diaginertia="0.0001 0.0001 0.0001"/>
              <geom fromto="0 0 0 0 0 -0.05" rgba="0.5 0.5 0.5 1"/>
              <body name="hand" pos="0 0 -0.05">
                <joint name="wrist_pitch" axis="0 1 0" damping="0.04" frictionloss="0.02"
                       armature="0.025"/>
                <inertial pos="0 0 -0.05" mass="0.15" diaginertia="0.0002 0.0002 0.0001"/>
                <geom fromto="0 0 0 0 0 -0.1" rgba="0.4 0.7 0.4 1"/>
                <body name="flange" pos="0 0 -0.1">
                  <joint name="flange_roll" axis="0 0 1" damping="0.015" frictionloss="0.005"
                         armature="0.024"/>
                  <inertial pos="0 0 -0.02" mass="0.05" diaginertia="0.00002 0.00002 0.00002"/>
                  <geom fromto="0 0 0 0 0 -0.04" rgba="0.9 0.9 0.2 1"/>
                  <site name="tip" pos="0 0 -0.04"/>
                  <body name="payload" pos="0 0 -0.04">
                    <inertial pos="0.03 0 -0.04" mass="0.35" diaginertia="0.00027 0.00027 0.00016"/>
                    <geom type="cylinder" fromto="0.03 0 0 0.03 0 -0.08" size="0.03"
                          rgba="0.8 0.2 0.2 1"/>
                  </body>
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
