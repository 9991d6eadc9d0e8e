<!--
  6-DOF piezo micromanipulator (the slave of the bilateral loop, paper Fig. 1 / Fig. 3).

  Device only: no world, light or <option>; scene_slave.xml and scene.xml add those (with
  <attach ... prefix="slave/"> the scene's <option> wins, so none is given here).

  Kinematics (serial, all joints through the tool tip at the home pose):
    base -> stage_x (slide x) -> stage_y (slide y) -> stage_z (slide z)
         -> tilt_roll (hinge x) -> tilt_pitch (hinge y) -> tilt_yaw (hinge z) -> tool (site tip)
  Joints x_flexure, y_flexure, z_flexure, roll_flexure, pitch_flexure, yaw_flexure (distinct from the
  master's x..yaw, so MasterSim finds its joints unambiguously in the combined scene.xml).

  Physics [assumed, typical of flexure-guided piezo stages; see README-slave.md]:
    * translation: flexure stiffness k_s = 2e5 N/m (joint stiffness), modal damping zeta ~ 0.05,
      equivalent masses 35 / 25 / 15 g (x / y / z: each stage carries the ones after it);
      commanded stroke +-50 um (100 um range), mechanical stops at +-60 um.
    * rotation: flexure stiffness 20 N m/rad, inertia ~1e-6 kg m^2, stroke +-5 mrad, stops at
      +-6 mrad (~0.34 deg).
    * own position servo per axis, computed by MuJoCo at every physics step (a piezo controller
      runs at 20-50 kHz, far above the 2.5 kHz bilateral loop):
          u = (k_s + K_p) x_ref - K_p x - K_d v     (general actuator, affine bias)
      i.e. stiffness feed-forward k_s x_ref plus PD on the error, so x -> x_ref exactly in
      free space; K_p = 0.5 k_s, K_d for zeta ~ 0.7 of the closed loop (x: ~470 Hz natural).
      ctrl is the position reference [m or rad]; ctrlrange is the stroke; forcerange is the
      piezo drive limit (25 N, 0.05 N m).
    * gravity: every moving body has gravcomp="1". On the real stage the controller's integral
      action carries the static load; without it the 15 g z stage would sag 0.49 um on 3e5 N/m,
      which would swamp the nanometre tracking errors this model is meant to show.
-->
<mujoco model="slave">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="slave">
      <geom contype="0" conaffinity="0" group="2" rgba="0.6 0.6 0.65 1"/>
      <default class="flexure_slide">
        <joint type="slide" stiffness="2e5" damping="8" range="-6e-5 6e-5" armature="0"/>
        <general gaintype="fixed" biastype="affine" gainprm="3e5" biasprm="0 -1e5 -140"
                 ctrlrange="-5e-5 5e-5" forcerange="-25 25"/>
      </default>
      <default class="flexure_hinge">
        <joint type="hinge" stiffness="20" damping="5e-4" range="-6e-3 6e-3" armature="1e-6"/>
        <general gaintype="fixed" biastype="affine" gainprm="30" biasprm="0 -10 -7.5e-3"
                 ctrlrange="-5e-3 5e-3" forcerange="-0.05 0.05"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="slave">
      <geom name="base_plate" type="box" size="0.02 0.02 0.002" pos="0 0 -0.012" rgba="0.3 0.3 0.35 1"/>
      <body name="stage_x" gravcomp="1">
        <inertial pos="0 0 0" mass="0.010" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="x_flexure" class="flexure_slide" axis="1 0 0"/>
        <geom name="stage_x_geom" type="box" size="0.015 0.015 0.002" pos="0 0 -0.008"/>
        <body name="stage_y" gravcomp="1">
          <inertial pos="0 0 0" mass="0.010" diaginertia="1e-6 1e-6 1e-6"/>
          <joint name="y_flexure" class="flexure_slide" axis="0 1 0"/>
          <geom name="stage_y_geom" type="box" size="0.012 0.012 0.002" pos="0 0 -0.004"/>
          <body name="stage_z" gravcomp="1">
            <inertial pos="0 0 0" mass="0.010" diaginertia="1e-6 1e-6 1e-6"/>
            <joint name="z_flexure" class="flexure_slide" axis="0 0 1"/>
            <geom name="stage_z_geom" type="cylinder" size="0.004 0.002" pos="0 0 -0.002"/>
            <body name="tilt_roll" gravcomp="1">
              <inertial pos="0 0 0" mass="0.001" diaginertia="1e-9 1e-9 1e-9"/>
              <joint name="roll_flexure" class="flexure_hinge" axis="1 0 0"/>
              <body name="tilt_pitch" gravcomp="1">
                <inertial pos="0 0 0" mass="0.001" diaginertia="1e-9 1e-9 1e-9"/>
                <joint name="pitch_flexure" class="flexure_hinge" axis="0 1 0"/>
                <body name="tilt_yaw" gravcomp="1">
                  <inertial pos="0 0 0" mass="0.001" diaginertia="1e-9 1e-9 1e-9"/>
                  <joint name="yaw_flexure" class="flexure_hinge" axis="0 0 1"/>
                  <body name="tool" gravcomp="1">
                    <inertial pos="0 0 0" mass="0.002" diaginertia="1e-8 1e-8 1e-8"/>
                    <geom name="needle" type="capsule" fromto="0 0 0.006 0 0 0.0001" size="0.0001" rgba="0.8 0.7 0.2 1"/>
                    <site name="tip" pos="0 0 0" size="0.0002"/>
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
    <general name="servo_x" joint="x_flexure" class="flexure_slide"/>
    <general name="servo_y" joint="y_flexure" class="flexure_slide"/>
    <general name="servo_z" joint="z_flexure" class="flexure_slide"/>
    <general name="servo_roll" joint="roll_flexure" class="flexure_hinge"/>
    <general name="servo_pitch" joint="pitch_flexure" class="flexure_hinge"/>
    <general name="servo_yaw" joint="yaw_flexure" class="flexure_hinge"/>
  </actuator>

  <sensor>
    <jointpos name="x_flexure_pos" joint="x_flexure"/>
    <jointpos name="y_flexure_pos" joint="y_flexure"/>
    <jointpos name="z_flexure_pos" joint="z_flexure"/>
    <jointpos name="roll_flexure_pos" joint="roll_flexure"/>
    <jointpos name="pitch_flexure_pos" joint="pitch_flexure"/>
    <jointpos name="yaw_flexure_pos" joint="yaw_flexure"/>
    <force name="tip_force" site="tip"/>
    <torque name="tip_torque" site="tip"/>
  </sensor>

  <keyframe>
    <key name="home" qpos="0 0 0 0 0 0" ctrl="0 0 0 0 0 0"/>
  </keyframe>
</mujoco>
