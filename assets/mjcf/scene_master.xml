<!--
  Scene for the master joystick alone: world, light, floor and the physics options.

  timestep 1e-4 s = 4 substeps per 0.4 ms control period, the default for the frictionloss
  (stiction) law (notes section 9); haptic.master.MasterSim sets its own timestep (4e-5 s for the
  smooth law of Eq. A1, which needs h <= 40 us) and rescales solreffriction to 2h.
  implicitfast: joint damping is integrated implicitly (unconditionally stable for any damping).
  Contacts are disabled: the device's geoms are visual only and contact detection costs time
  in the 2.5 kHz loop. Constraint islands are disabled too: the device is one kinematic chain,
  so island discovery finds a single island every step and only adds ~10 % to mj_step.
-->
<mujoco model="scene_master">
  <option timestep="1e-4" integrator="implicitfast">
    <flag contact="disable" island="disable"/>
  </option>

  <include file="master.xml"/>

  <statistic center="0 0 0" extent="1.0"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="120" elevation="-20"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4"
             rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5" reflectance="0.2"/>
  </asset>

  <worldbody>
    <light pos="0 0 2.5" dir="0 0 -1" directional="true"/>
    <geom name="floor" pos="0 0 -0.5" size="0 0 0.05" type="plane" material="groundplane"
          contype="0" conaffinity="0"/>
  </worldbody>
</mujoco>
