<!--
  RAiN2 (Univ. of Pisa, 2007, thesis §4.1): one robot, no world.
  Arena scenes attach it (dm_control.mjcf), which namespaces every name.

  Frame: x forward, y left, z up; the origin is the chassis centre on the floor,
  which is also the midpoint of the wheel axle. The free joint is added by the arena
  assembly on the attachment frame (dm_control's convention for attached walkers).
  Values and their sources (docs/design/plant.md derives each):
    chassis 14 x 13 x 8 cm (thesis §4.1), 0.65 kg with electronics and a 7.2 V pack (estimated);
    wheels r = 28.47 mm (805 ticks / 100 ms = 0.3 m/s with 4800 ticks/rev), 30 g; the tyre's
      collision shape is a sphere of the wheel's radius (one contact point under the axle);
      rubber on a dry hard floor, mu = 0.8 (kinetic, Serway Table 5.2 / Engineering ToolBox);
    DC gearmotors of the Pololu 75:1 Micro Metal Gearmotor LP 6V class (datasheet Rev 2.0):
      R = 16.7 ohm, k_t = k_e = 3.97 mN m/A, G = 75.81, gearbox efficiency 0.64 (from stall torque),
      gain = eta G k_t / R * 7.2 V = 0.0825 N m per unit duty,
      bias = -eta G^2 k_t k_e / R = -0.00345 N m s/rad (back-EMF),
      frictionloss = G k_t I_0 = 6.0 mN m (the no-load current's torque at the output),
      armature = rotor 2e-8 kg m^2 x G^2 (rotor not published: estimated from its size);
    contacts solref 4 ms: a rubber tyre's vertical stiffness (docs/design/plant.md);
    five Sharp GP2D12 IR rangefinders (hardware/ir.py) on sites facing 0, +-45, +-90 deg.
  The motor's H-bridge (coast/brake) is modelled in src/rain_twin/hardware/motor.py.
-->
<mujoco model="rain2">
  <compiler angle="radian" autolimits="true"/>

  <asset>
    <texture name="marker" type="2d" builtin="checker" rgb1="0.95 0.95 0.95" rgb2="0.1 0.1 0.1"
      width="256" height="256"/>
    <material name="marker" texture="marker" texuniform="false"/>
    <material name="chassis" rgba="0.25 0.35 0.55 1"/>
    <material name="tyre" rgba="0.08 0.08 0.08 1"/>
    <material name="battery" rgba="0.7 0.55 0.1 1"/>
    <material name="sensor" rgba="0.9 0.2 0.1 1"/>
  </asset>

  <default>
    <default class="rain2">
      <joint damping="1e-4"/>
      <geom solref="0.004 1" solimp="0.95 0.99 0.001"/>
      <default class="visual">
        <geom type="box" contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="collision">
        <geom group="3" density="0"/>
        <default class="tyre">
          <geom type="sphere" size="0.02847" condim="3" friction="0.8 0.0016 0.00043"
            priority="1"/>
        </default>
        <default class="caster">
          <!-- a ball caster: frictionless, its condim wins through priority -->
          <geom type="sphere" size="0.01" condim="1" priority="2"/>
        </default>
      </default>
      <default class="wheel">
        <!-- hardware/motor.py derives these: armature = rotor inertia x G^2; frictionloss =
             the no-load current's torque through the gearbox; a stiff friction constraint -->
        <joint type="hinge" axis="0 1 0" armature="1.1494e-4" frictionloss="0.0060125" damping="0"
          solreffriction="0.002 1" solimpfriction="0.99 0.999 0.001"/>
      </default>
      <default class="motor">
        <general dyntype="none" gaintype="fixed" biastype="affine" gainprm="0.0825301"
          biasprm="0 0 -0.00344593" ctrlrange="-1 1"/>
      </default>
      <default class="ir">
        <site type="box" size="0.004 0.006 0.004" group="4" material="sensor"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="chassis" childclass="rain2">
      <inertial pos="-0.01 0 0.045" mass="0.65" diaginertia="1.262e-3 1.408e-3 1.977e-3"/>
      <!-- the 14 x 13 x 8 cm chassis, bottom 5 mm above the floor -->
      <geom name="chassis_collision" class="collision" type="box" size="0.07 0.065 0.04"
        pos="0 0 0.045"/>
      <geom name="chassis_visual" class="visual" size="0.07 0.065 0.04" pos="0 0 0.045"
        material="chassis"/>
      <geom name="battery_visual" class="visual" size="0.03 0.035 0.012" pos="-0.03 0 0.02"
        material="battery"/>
      <!-- marker plate: the texture the overhead camera recognises (§5.3) -->
      <geom name="marker_plate" class="visual" size="0.06 0.06 0.001" pos="0 0 0.086"
        material="marker"/>
      <geom name="caster_collision" class="caster" pos="-0.055 0 0.01"/>
      <geom name="caster_visual" class="visual" type="sphere" size="0.01" pos="-0.055 0 0.01"
        material="tyre"/>
      <site name="centre" pos="0 0 0.045" size="0.005" group="4"/>
      <!-- Sharp GP2D12 IR rangefinders, 6.8 cm up: above the tyres (top at 5.7 cm), so the
           side sensors never see their own wheel. Each beam looks along its site's +z axis;
           hardware/ir.py casts the beam's rays (mj_ray) when the sensor measures, so there is
           no MuJoCo rangefinder sensor to compute on every step. -->
      <site name="ir_s1_right" class="ir" pos="0 -0.065 0.068" zaxis="0 -1 0"/>
      <site name="ir_s2_front_right" class="ir" pos="0.07 -0.045 0.068" zaxis="0.70710678 -0.70710678 0"/>
      <site name="ir_s3_front" class="ir" pos="0.07 0 0.068" zaxis="1 0 0"/>
      <site name="ir_s4_front_left" class="ir" pos="0.07 0.045 0.068" zaxis="0.70710678 0.70710678 0"/>
      <site name="ir_s5_left" class="ir" pos="0 0.065 0.068" zaxis="0 1 0"/>

      <body name="wheel_left" pos="0 0.0575 0.02847">
        <joint name="wheel_left" class="wheel"/>
        <inertial pos="0 0 0" mass="0.03" diaginertia="6.64e-6 1.216e-5 6.64e-6"/>
        <geom name="wheel_left_collision" class="tyre"/>
        <geom name="wheel_left_visual" class="visual" type="cylinder" size="0.02847 0.0075"
          quat="0.70710678 0.70710678 0 0" material="tyre"/>
      </body>
      <body name="wheel_right" pos="0 -0.0575 0.02847">
        <joint name="wheel_right" class="wheel"/>
        <inertial pos="0 0 0" mass="0.03" diaginertia="6.64e-6 1.216e-5 6.64e-6"/>
        <geom name="wheel_right_collision" class="tyre"/>
        <geom name="wheel_right_visual" class="visual" type="cylinder" size="0.02847 0.0075"
          quat="0.70710678 0.70710678 0 0" material="tyre"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <general name="motor_left" class="motor" joint="wheel_left"/>
    <general name="motor_right" class="motor" joint="wheel_right"/>
  </actuator>

  <sensor>
    <jointpos name="wheel_left_angle" joint="wheel_left"/>
    <jointpos name="wheel_right_angle" joint="wheel_right"/>
    <framepos name="centre_pos" objtype="site" objname="centre"/>
    <framexaxis name="heading" objtype="site" objname="centre"/>
  </sensor>
</mujoco>
