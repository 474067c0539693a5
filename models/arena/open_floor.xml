<!--
  Open floor: the lab of arena.xml without walls, on a 6 x 6 m floor, for open-loop and
  long straight-line tests. Same camera and lights.
  Robots (models/rain2.xml) and box obstacles are attached from Python
  (src/rain_twin/world/assembly.py). World frame: x east, y north, z up, origin at the
  arena centre, right under the camera.

  overhead: a 640x480 webcam of the Logitech Orbit's class, looking straight down, vertical
  field of view 40 deg (horizontal 51.8 deg, diagonal 62 deg): it sees 1.94 x 1.46 m of floor.
  Image axes: u along +x, v along -y (R = diag(1, -1, -1) of §5.2).
-->
<mujoco model="rain2_open_floor">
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
    <material name="floor" texture="floor" texrepeat="20 20" reflectance="0"/>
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
    <geom name="floor" class="arena" type="plane" size="3 3 0.05" material="floor"/>
    <camera name="overhead" pos="0 0 2.0" fovy="40" resolution="640 480"/>
  </worldbody>
</mujoco>
