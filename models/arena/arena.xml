<!--
  The RAiN2 lab floor (thesis §6.1): a 1.80 x 1.30 m walled arena under a webcam 2 m up.
  open_floor.xml is the same room without walls and with a 6 x 6 m floor.
  Robots (models/rain2.xml) and box obstacles are attached from Python
  (src/rain_twin/world/assembly.py). World frame: x east, y north, z up, origin at the
  arena centre, right under the camera.

  overhead: a 640x480 webcam of the Logitech Orbit's class, looking straight down, vertical
  field of view 40 deg (horizontal 51.8 deg, diagonal 62 deg): it sees 1.94 x 1.46 m of floor.
  Image axes: u along +x, v along -y (R = diag(1, -1, -1) of §5.2).
-->
<mujoco model="rain2_arena">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" cone="pyramidal"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0 0 0"/>
    <quality shadowsize="2048" offsamples="0"/>
  </visual>

  <asset>
    <texture name="floor" type="2d" builtin="flat" rgb1="0.62 0.62 0.6" width="64" height="64"
      mark="random" random="0.02" markrgb="0.55 0.55 0.53"/>
    <material name="floor" texture="floor" texrepeat="8 8" reflectance="0"/>
    <material name="wall" rgba="0.82 0.8 0.74 1"/>
    <material name="obstacle" rgba="0.55 0.3 0.2 1"/>
  </asset>

  <default>
    <default class="arena">
      <geom condim="3" friction="1 0.005 0.0001"/>
      <default class="wall">
        <geom type="box" material="wall" group="0"/>
      </default>
      <default class="obstacle">
        <geom type="box" material="obstacle" group="0"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light name="key" pos="0 0 3" dir="0 0 -1" directional="true" diffuse="0.35 0.35 0.35"
      specular="0 0 0" castshadow="false"/>
    <geom name="floor" class="arena" type="plane" size="1.2 1.0 0.05" material="floor"/>
    <body name="walls" childclass="arena">
      <geom name="wall_north" class="wall" size="0.92 0.01 0.075" pos="0 0.66 0.075"/>
      <geom name="wall_south" class="wall" size="0.92 0.01 0.075" pos="0 -0.66 0.075"/>
      <geom name="wall_east" class="wall" size="0.01 0.65 0.075" pos="0.91 0 0.075"/>
      <geom name="wall_west" class="wall" size="0.01 0.65 0.075" pos="-0.91 0 0.075"/>
    </body>
    <camera name="overhead" pos="0 0 2.0" fovy="40" resolution="640 480"/>
  </worldbody>
</mujoco>
