<!--
  Slave scene: the piezo micromanipulator (slave.xml) in front of its contact environment.

  Environment [assumed; parameters are read by haptic/bilateral.py from <custom> below]:
    * stiff wall: a plane normal to -x at x = +30 um from the tool tip's home position,
      unilateral spring-damper k = 1e4 N/m, b = 2 N s/m (metal/glass against a stiff probe);
    * soft sample: a cell-like body below the tip, surface at z = -20 um, unilateral
      Kelvin-Voigt k = 100 N/m, b = 0.05 N s/m (order of a cell or hydrogel, notes section 11).
  The geoms are visual (contype 0): the contact forces are the explicit laws above, applied to the
  tool body once per control period by the bilateral loop, so that the stiffness the operator
  should feel, alpha_f * alpha_p * k_env, is known exactly (MuJoCo's soft contact would make k
  depend on the constraint's effective mass, notes section 9).
-->
<mujoco model="slave scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="1e-4" integrator="implicitfast"/>

  <asset>
    <model name="slave" file="slave.xml"/>
  </asset>

  <custom>
    <numeric name="wall_pos_x_m" data="3e-5"/>
    <numeric name="wall_stiffness_n_per_m" data="1e4"/>
    <numeric name="wall_damping_n_s_per_m" data="2"/>
    <numeric name="sample_surface_z_m" data="-2e-5"/>
    <numeric name="sample_stiffness_n_per_m" data="100"/>
    <numeric name="sample_damping_n_s_per_m" data="0.05"/>
  </custom>

  <visual>
    <global offwidth="1280" offheight="960"/>
  </visual>

  <worldbody>
    <light name="key" pos="0 -0.1 0.2" dir="0 0.5 -1"/>
    <frame name="slave_mount" pos="0 0 0">
      <attach model="slave" body="base" prefix="slave/"/>
      <geom name="wall" type="box" size="0.0005 0.004 0.004" pos="0.00053 0 0" contype="0" conaffinity="0"
            rgba="0.5 0.6 0.8 0.5"/>
      <geom name="sample" type="ellipsoid" size="0.002 0.002 0.0005" pos="0 0 -0.00052" contype="0"
            conaffinity="0" rgba="0.9 0.5 0.5 0.6"/>
    </frame>
  </worldbody>
</mujoco>
