<!--
  A Franka-like 7-joint arm with a pushing tool, written for mjx_robust (no mesh assets).

  Kinematics: the Panda's published modified (Craig) Denavit-Hartenberg parameters
  (a_{i-1}, d_i, alpha_{i-1}) =
    J1 (0, 0.333, 0)  J2 (0, 0, -pi/2)  J3 (0, 0.316, pi/2)  J4 (0.0825, 0, pi/2)
    J5 (-0.0825, 0.384, -pi/2)  J6 (0, 0, pi/2)  J7 (0.088, 0, pi/2)  flange (0, 0.107, 0)
  Each body i sits at pos = (a, -d sin(alpha), d cos(alpha)), quat = RotX(alpha) in its parent,
  and turns about its own z axis. Joint limits (rad) and torque limits (N m: 87 for joints 1-4,
  12 for 5-7) are the Panda's published ones. Link masses (kg) are the published identified
  values (4.971, 0.647, 3.229, 3.588, 1.226, 1.667, 0.736; hand 0.73); the links' shapes, hence
  their centres of mass and inertias, are our own primitive capsules and boxes, so the inertias
  are approximations. Armature and damping stand in for the reflected rotor inertia and joint
  friction (modelling choices, not published values).

  The hand carries a pushing rod (capsule, radius 12 mm) along its approach axis; the site
  `pusher_tip` is the centre of the rod's front cap, with the hand's orientation.
  Collision: every geom has contype = conaffinity = 0; the scene declares explicit
  <pair>s (only the rod touches the pushed object), which keeps MJX's contact set small.
-->
<mujoco model="franka_like_arm">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="arm">
      <joint type="hinge" axis="0 0 1" armature="0.1" damping="0.1"/>
      <geom type="capsule" contype="0" conaffinity="0" group="1" rgba="0.92 0.92 0.95 1"/>
      <motor ctrllimited="true"/>
      <default class="wrist">
        <joint armature="0.05" damping="0.05"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link0" childclass="arm">
      <geom name="link0_geom" fromto="0 0 0.03 0 0 0.16" size="0.075" mass="0.63"/>
      <body name="link1" pos="0 0 0.333">
        <joint name="joint1" range="-2.8973 2.8973"/>
        <geom name="link1_geom" fromto="0 0 -0.19 0 0 -0.02" size="0.065" mass="4.971"/>
        <body name="link2" quat="0.707107 -0.707107 0 0">
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom name="link2_geom" fromto="0 0 0 0 -0.19 0" size="0.065" mass="0.647"/>
          <body name="link3" pos="0 -0.316 0" quat="0.707107 0.707107 0 0">
            <joint name="joint3" range="-2.8973 2.8973"/>
            <geom name="link3_geom" fromto="0 0 -0.14 0 0 -0.03" size="0.06" mass="2.0"/>
            <geom name="link3_elbow" fromto="0 0 0 0.0825 0 0" size="0.055" mass="1.229"/>
            <body name="link4" pos="0.0825 0 0" quat="0.707107 0.707107 0 0">
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom name="link4_geom" fromto="0 0 0 -0.0825 0.09 0" size="0.055" mass="3.588"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="0.707107 -0.707107 0 0">
                <joint name="joint5" class="wrist" range="-2.8973 2.8973"/>
                <geom name="link5_geom" fromto="0 0.03 -0.26 0 0.03 -0.05" size="0.05" mass="1.0"/>
                <geom name="link5_wrist" fromto="0 0 -0.05 0 0 0" size="0.05" mass="0.226"/>
                <body name="link6" quat="0.707107 0.707107 0 0">
                  <joint name="joint6" class="wrist" range="-0.0175 3.7525"/>
                  <geom name="link6_geom" fromto="0 0 0 0.088 0 0" size="0.05" mass="1.667"/>
                  <body name="link7" pos="0.088 0 0" quat="0.707107 0.707107 0 0">
                    <joint name="joint7" class="wrist" range="-2.8973 2.8973"/>
                    <geom name="link7_geom" fromto="0 0 -0.03 0 0 0.09" size="0.045" mass="0.736"/>
                    <body name="hand" pos="0 0 0.107" quat="0.92388 0 0 -0.382683">
                      <geom name="hand_geom" type="box" pos="0 0 0.03" size="0.03 0.1 0.03" mass="0.73" rgba="0.3 0.3 0.32 1"/>
                      <geom name="pusher" type="capsule" fromto="0 0 0.06 0 0 0.26" size="0.012" mass="0.1" rgba="0.85 0.45 0.1 1"/>
                      <site name="pusher_tip" pos="0 0 0.26" size="0.005"/>
                    </body>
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
    <motor name="tau1" joint="joint1" ctrlrange="-87 87" class="arm"/>
    <motor name="tau2" joint="joint2" ctrlrange="-87 87" class="arm"/>
    <motor name="tau3" joint="joint3" ctrlrange="-87 87" class="arm"/>
    <motor name="tau4" joint="joint4" ctrlrange="-87 87" class="arm"/>
    <motor name="tau5" joint="joint5" ctrlrange="-12 12" class="arm"/>
    <motor name="tau6" joint="joint6" ctrlrange="-12 12" class="arm"/>
    <motor name="tau7" joint="joint7" ctrlrange="-12 12" class="arm"/>
  </actuator>
</mujoco>
