<!--
  Bilateral scene: the 6-DOF master joystick (master.xml) and the 6-DOF piezo micromanipulator
  (slave.xml) in one model, attached with name prefixes so their identical element names (x, y, z,
  roll, pitch, yaw, *_pos sensors) stay distinct: master/x, master/motor_x, master/ft, slave/x,
  slave/servo_x, slave/tip ...

  <option> lives here and wins over the children (MuJoCo 4 <attach>, notes section 7):
  timestep 1e-4 s = 4 substeps per 0.4 ms control period (the stiction-law default of
  haptic.master.MasterSim, which may rewrite it); implicitfast integrates the joint and servo
  damping implicitly. Contacts are disabled: the geoms are visual and the slave's environment
  (stiff wall, soft sample) is an explicit force law, parameters in <custom> below (the same as
  scene_slave.xml, see README-slave.md).

  The slave sits beside the master, 0.8 m along +x; both devices are at their home pose at qpos 0
  (master 12 DOF tree first: y z x yaw pitch roll, then the slave x y z roll pitch yaw).
-->
<mujoco model="scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="1e-4" integrator="implicitfast">
    <flag contact="disable"/>
  </option>

  <asset>
    <model name="master" file="master.xml"/>
    <model name="slave" file="slave.xml"/>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4"
             rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5" reflectance="0.2"/>
  </asset>

  <custom>
    <numeric name="wall_pos_x_m" data="3e-5"/>
    <numeric name="wall_stiffness_n_per_m" data="1e4"/>
    <numeric name="wall_damping_n_s_per_m" data="2"/>
    <numeric name="sample_surface_z_m" data="-2e-5"/>
    <numeric name="sample_stiffness_n_per_m" data="100"/>
    <numeric name="sample_damping_n_s_per_m" data="0.05"/>
  </custom>

  <statistic center="0.4 0 0" extent="1.2"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="120" elevation="-20" offwidth="1280" offheight="960"/>
  </visual>

  <worldbody>
    <light pos="0 0 2.5" dir="0 0 -1" directional="true"/>
    <geom name="floor" pos="0 0 -0.5" size="0 0 0.05" type="plane" material="groundplane"
          contype="0" conaffinity="0"/>
    <frame name="master_mount" pos="0 0 0">
      <attach model="master" body="base" prefix="master/"/>
    </frame>
    <frame name="slave_mount" pos="0.8 0 -0.3">
      <attach model="slave" body="base" prefix="slave/"/>
      <geom name="wall" type="box" size="0.0005 0.004 0.004" pos="0.00053 0 0" contype="0" conaffinity="0"
            rgba="0.5 0.6 0.8 0.5"/>
      <geom name="sample" type="ellipsoid" size="0.002 0.002 0.0005" pos="0 0 -0.00052" contype="0"
            conaffinity="0" rgba="0.9 0.5 0.5 0.6"/>
    </frame>
  </worldbody>
</mujoco>
