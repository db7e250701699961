<!-- COMAN on a flat floor: robot from coman.xml, plus floor, light and the ground-reaction sensors
     that need the floor geom. -->
<mujoco model="coman scene">
  <include file="coman.xml"/>

  <statistic center="0 0 0.5" extent="1.2"/>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="150" elevation="-15"/>
  </visual>

  <asset>
    <!-- a smooth gradient needs few pixels: 32 x 192 (the usual 512 x 3072 made 4.7 MB of the
         model's 5 MB, copied and hashed by every run's set-up) -->
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="32" height="192"/>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4"
             rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5" reflectance="0.2"/>
  </asset>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <!-- Friction 1.0 as in the COMAN Gazebo description (coman.gazebo.xacro, mu 1.0). -->
    <geom name="floor" type="plane" size="0 0 0.05" material="groundplane" contype="1" conaffinity="3"
          friction="1.0 0.005 0.0001"/>
  </worldbody>

  <sensor>
    <!-- Ground reaction on each foot (floor first, so the force is the one acting on the foot, +z up),
         reduced to one synthetic contact at the centre of pressure, world frame. -->
    <contact name="l_foot_wrench" geom1="floor" body2="LFoot" data="found force torque pos" reduce="netforce"/>
    <contact name="r_foot_wrench" geom1="floor" body2="RFoot" data="found force torque pos" reduce="netforce"/>
  </sensor>
</mujoco>
