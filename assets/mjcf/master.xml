<!--
  6-DOF haptic master joystick (paper Section 2 / Fig. 1): three prismatic axes over an 800 mm
  cube carrying a three-axis gimbal of +-60 deg, each axis driven by a geared DC motor through a
  friction drive. Model card with every number's source: README.md in this folder.

  Device only: no world, light or <option>. scene_master.xml adds those (a plain <include> here;
  with <attach ... prefix="master/"> the scene's <option> wins and a child's timestep is dropped).

  Kinematic tree (depth first = MuJoCo dof order y, z, x, yaw, pitch, roll):
    base -> ycar (slide y) -> zcar (slide z) -> xcar (slide x)
         -> yaw_link (hinge z) -> pitch_link (hinge y) -> roll_link (hinge x) -> handle -> grip (site ft)
  The three hinge axes intersect at the gimbal centre; every moving body's centre of mass is on
  that point (the handle is counterbalanced), so the mass matrix is diagonal at the home pose and
  each axis is the 1-DOF plant of the paper (Eqs. 25, 27, 42).

  Equivalent mass per axis = downstream body masses + actuator armature * gear^2:
    x: 0.30 + 3 x 0.05 + 0.15 + 0.001 = 0.601 kg     + 7.849694444e-07 * 600^2 = 0.883589 kg (Appendix A)
    z: 0.35 + 0.601 = 0.951 kg                       + 8.305555556e-07 * 600^2 = 1.25 kg     (assumed)
    y: 1.10 + 0.951 = 2.051 kg                       + 2.080555556e-06 * 600^2 = 2.80 kg     (assumed)
    roll / pitch / yaw: link inertias 3.2001e-4 / 3.5001e-4 / 1.0001e-4 kg m^2 + armature * 20^2
                        = 2.0e-3 kg m^2 each at the home pose (assumed)
  The friction levels below are the static level F_C + F_S; haptic.master.MasterSim rewrites them
  every control step with the Stribeck curve (or removes them for the smooth / none laws) and
  rescales solreffriction to 2h for its physics timestep h.
-->
<mujoco model="master">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="master">
      <geom contype="0" conaffinity="0" group="2" rgba="0.75 0.75 0.78 1"/>
      <site group="4" rgba="1 0.3 0.3 1" size="0.005"/>
      <!-- Sign-of-velocity friction as a constraint (notes section 6, option A): solref time constant
           2h (the refsafe minimum; 2e-4 s for h = 0.1 ms) and solimp 0.9999 make it true stiction;
           MuJoCo's defaults (0.02 1 / 0.9) creep at 2.1 mm/s under 1 N on X. -->
      <joint solreffriction="0.0002 1" solimpfriction="0.9999 0.9999 0.001 0.5 2"/>
      <!-- Translations: planetary N = 6 on a 10 mm friction wheel, gear = 6 / 0.01 m = 600 1/m;
           a +-0.1 N m motor gives +-60 N at the handle (notes section 8). -->
      <default class="translation">
        <joint type="slide" range="-0.4 0.4"/>
        <motor gear="600" ctrlrange="-0.1 0.1" forcerange="-0.1 0.1"/>
      </default>
      <!-- Rotations: capstan gear 20, +-0.05 N m motor -> +-1 N m at the gimbal (notes section 8). -->
      <default class="rotation">
        <!-- +-60 deg = +-pi/3 rad -->
        <joint type="hinge" range="-1.047197551 1.047197551"/>
        <motor gear="20" ctrlrange="-0.05 0.05" forcerange="-0.05 0.05"/>
      </default>
      <default class="frame">
        <geom type="capsule" size="0.006" rgba="0.25 0.25 0.3 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <!-- base: the fixed frame, origin at the centre of the 800 mm workspace cube (home pose). -->
    <body name="base" childclass="master">
      <geom class="frame" name="frame_y_low_left" fromto="-0.45 -0.45 -0.45 -0.45 0.45 -0.45"/>
      <geom class="frame" name="frame_y_low_right" fromto="0.45 -0.45 -0.45 0.45 0.45 -0.45"/>
      <geom class="frame" name="frame_x_low_back" fromto="-0.45 -0.45 -0.45 0.45 -0.45 -0.45"/>
      <geom class="frame" name="frame_x_low_front" fromto="-0.45 0.45 -0.45 0.45 0.45 -0.45"/>

      <!-- Y carriage (base axis): carries Z and X. Mass 1.10 kg ASSUMED. -->
      <body name="ycar" gravcomp="1">
        <inertial pos="0 0 0" mass="1.10" diaginertia="0.05 0.05 0.05"/>
        <!-- damping = nu_y 8.0 N s/m, frictionloss = F_C + F_S = 1.10 + 4.00 N (params.Y_AXIS_ASSUMED) -->
        <joint name="y" class="translation" axis="0 1 0" damping="8.0" frictionloss="5.10"/>
        <geom name="ycar_beam" type="box" size="0.45 0.02 0.02" pos="0 0 -0.43" rgba="0.35 0.45 0.6 1"/>

        <!-- Z carriage (vertical, counterbalanced by gravcomp): carries X. Mass 0.35 kg ASSUMED. -->
        <body name="zcar" gravcomp="1">
          <inertial pos="0 0 0" mass="0.35" diaginertia="0.01 0.01 0.01"/>
          <!-- damping = nu_z 3.6 N s/m, frictionloss = 0.50 + 1.90 N (params.Z_AXIS_ASSUMED) -->
          <joint name="z" class="translation" axis="0 0 1" damping="3.6" frictionloss="2.40"/>
          <geom name="zcar_post" type="box" size="0.015 0.015 0.45" pos="-0.45 0 0" rgba="0.35 0.6 0.45 1"/>

          <!-- X carriage: the identified axis. Mass 0.30 kg (notes section 8 example split). -->
          <body name="xcar" gravcomp="1">
            <inertial pos="0 0 0" mass="0.30" diaginertia="0.005 0.005 0.005"/>
            <!-- damping = nu_e 2.553179 N s/m, frictionloss = F_C + F_S = 0.359320 + 1.325010 N
                 (Appendix A fromAI(1), (4), (5)) -->
            <joint name="x" class="translation" axis="1 0 0" damping="2.553179" frictionloss="1.68433"/>
            <geom name="xcar_arm" type="box" size="0.225 0.012 0.012" pos="-0.225 0 0" rgba="0.6 0.35 0.35 1"/>

            <!-- Gimbal. Rotational parameters ASSUMED (params.ROT_AXIS_ASSUMED): damping 5e-3 N m s/rad,
                 frictionloss F_C + F_S = 4e-3 + 1e-2 N m. -->
            <body name="yaw_link" gravcomp="1">
              <inertial pos="0 0 0" mass="0.05" diaginertia="4e-5 4e-5 4e-5"/>
              <joint name="yaw" class="rotation" axis="0 0 1" damping="5e-3" frictionloss="0.014"/>
              <geom name="yaw_fork" type="cylinder" size="0.03 0.005" pos="0 0 -0.04" rgba="0.5 0.5 0.55 1"/>

              <body name="pitch_link" gravcomp="1">
                <inertial pos="0 0 0" mass="0.05" diaginertia="3e-5 3e-5 3e-5"/>
                <joint name="pitch" class="rotation" axis="0 1 0" damping="5e-3" frictionloss="0.014"/>
                <geom name="pitch_ring" type="cylinder" size="0.025 0.004" zaxis="0 1 0" rgba="0.55 0.55 0.6 1"/>

                <body name="roll_link" gravcomp="1">
                  <inertial pos="0 0 0" mass="0.05" diaginertia="2e-5 2e-5 2e-5"/>
                  <joint name="roll" class="rotation" axis="1 0 0" damping="5e-3" frictionloss="0.014"/>
                  <geom name="roll_ring" type="cylinder" size="0.02 0.004" zaxis="1 0 0" rgba="0.6 0.6 0.65 1"/>

                  <!-- Handle stick, counterbalanced so its COM is on the gimbal centre. -->
                  <body name="handle" gravcomp="1">
                    <inertial pos="0 0 0" mass="0.15" diaginertia="3e-4 3e-4 1e-5"/>
                    <geom name="handle_stick" type="capsule" fromto="0 0 -0.03 0 0 0.10" size="0.012"
                          rgba="0.15 0.15 0.15 1"/>
                    <geom name="handle_knob" type="sphere" size="0.022" pos="0 0 0.11" rgba="0.8 0.2 0.2 1"/>

                    <!-- Grip: 1 g body welded to the handle that carries the F/T sensor. The sensor reads
                         the handle-on-grip force, so a near-massless grip makes that (minus its weight)
                         the operator's force (notes section 9). The site and the grip's COM sit on the
                         gimbal centre: the operator wrench (xfrc_applied, acting at the COM) is referred
                         to the handle frame of the per-axis model, so forces move only the slides and
                         torques only the gimbal. -->
                    <body name="grip" gravcomp="1">
                      <inertial pos="0 0 0" mass="0.001" diaginertia="1e-8 1e-8 1e-8"/>
                      <site name="ft" pos="0 0 0"/>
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

  <!-- Motors in AXIS_NAMES order (x, y, z, roll, pitch, yaw), so ctrl is in that order.
       armature = reflected rotor inertia (actuator armature is multiplied by gear^2 into the joint's
       inertia; a gear change rescales it automatically, notes section 8). -->
  <actuator>
    <motor name="motor_x" joint="x" class="translation" armature="7.849694444e-07"/>
    <motor name="motor_y" joint="y" class="translation" armature="2.080555556e-06"/>
    <motor name="motor_z" joint="z" class="translation" armature="8.305555556e-07"/>
    <motor name="motor_roll" joint="roll" class="rotation" armature="4.199975e-06"/>
    <motor name="motor_pitch" joint="pitch" class="rotation" armature="4.124975e-06"/>
    <motor name="motor_yaw" joint="yaw" class="rotation" armature="4.749975e-06"/>
  </actuator>

  <sensor>
    <jointpos name="x_pos" joint="x"/>
    <jointpos name="y_pos" joint="y"/>
    <jointpos name="z_pos" joint="z"/>
    <jointpos name="roll_pos" joint="roll"/>
    <jointpos name="pitch_pos" joint="pitch"/>
    <jointpos name="yaw_pos" joint="yaw"/>
    <jointvel name="x_vel" joint="x"/>
    <jointvel name="y_vel" joint="y"/>
    <jointvel name="z_vel" joint="z"/>
    <jointvel name="roll_vel" joint="roll"/>
    <jointvel name="pitch_vel" joint="pitch"/>
    <jointvel name="yaw_vel" joint="yaw"/>
    <!-- actuatorfrc is the motor-side torque [N m]; times gear it is the joint force. -->
    <actuatorfrc name="motor_x_frc" actuator="motor_x"/>
    <actuatorfrc name="motor_y_frc" actuator="motor_y"/>
    <actuatorfrc name="motor_z_frc" actuator="motor_z"/>
    <actuatorfrc name="motor_roll_frc" actuator="motor_roll"/>
    <actuatorfrc name="motor_pitch_frc" actuator="motor_pitch"/>
    <actuatorfrc name="motor_yaw_frc" actuator="motor_yaw"/>
    <!-- Handle-on-grip force and torque in the ft site frame, gravity included. -->
    <force name="ft_force" site="ft"/>
    <torque name="ft_torque" site="ft"/>
  </sensor>

  <keyframe>
    <key name="home" qpos="0 0 0 0 0 0" ctrl="0 0 0 0 0 0"/>
  </keyframe>
</mujoco>
