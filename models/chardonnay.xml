<!--
  The Flying Chardonnay (DESIGN.md, "Flying Chardonnay"; seed 003): a planar
  drone carrying a cup on a rod pinned at its centre of mass.

  Coordinates: the course's North-Down frame in MuJoCo's z-up world.
  north = MuJoCo x, down = -z.  Degrees of freedom:
    rn     slide along +x                    [m]
    rd     slide along -z (qpos is d itself) [m]
    theta  drone pitch, hinge about -y       [rad]
    gamma  rod angle relative to the drone, a passive hinge about -y at the
           drone's centre [rad]
  With both hinges about -y the drone's up-axis is (-sin theta, cos theta) in
  (x, z), i.e. thrust along -(sin theta, cos theta) in (n, d), and the cup at
  body z = l on the rod sits at p_drone - l (sin alpha, cos alpha) in (n, d),
  alpha = theta + gamma: exactly the course's signs (tests/test_chardonnay_plant.py).

  Rotor T1 sits at -ld along the drone's x axis, T2 at +ld, so that
  J theta'' = (T2 - T1) ld.

  Drag -CD (v - w) on the drone: joint damping CD on the two slides gives
  -CD v at every physics step (RK4 evaluates passive forces at every stage);
  quadsim/chardonnay_plant.py adds the constant generalized force CD w.

  Units: SI.  The numbers are the chardonnay2021 set (md = mc = l = ld = J = 1,
  CD = 0.01, g = 10); quadsim.chardonnay_plant rewrites masses, inertia, rod
  length, rotor arm, drag, thrust range, gravity and timestep through
  mujoco.MjSpec before compiling.
-->
<mujoco model="chardonnay">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.001" integrator="RK4" gravity="0 0 -10">
    <flag contact="disable"/>
  </option>

  <default>
    <default class="chardonnay">
      <geom contype="0" conaffinity="0" density="0"/>
      <default class="slide">
        <joint type="slide" damping="0.01"/>
      </default>
      <default class="visual">
        <geom group="2" rgba="0.2 0.2 0.25 1"/>
      </default>
      <default class="rotor">
        <geom type="cylinder" size="0.25 0.02" group="2" rgba="0.8 0.3 0.2 0.6"/>
      </default>
      <default class="glass">
        <geom group="2" rgba="0.75 0.85 0.95 0.35"/>
      </default>
      <!-- thrust along the rotor site's z axis (the drone's up-axis), in [N] -->
      <default class="thrust">
        <motor gear="0 0 1 0 0 0" ctrlrange="0 80"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light pos="0 -8 8" dir="0 1 -1" directional="true"/>
    <body name="drone" pos="0 0 0" childclass="chardonnay">
      <joint name="rn" class="slide" axis="1 0 0"/>
      <joint name="rd" class="slide" axis="0 0 -1"/>
      <joint name="theta" type="hinge" axis="0 -1 0"/>
      <!-- drone mass md [kg]; the y entry is the pitch inertia J [kg m^2] -->
      <inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>
      <geom name="frame" class="visual" type="box" size="1 0.1 0.04"/>
      <geom name="rotor1" class="rotor" pos="-1 0 0.06"/>
      <geom name="rotor2" class="rotor" pos="1 0 0.06"/>
      <site name="thrust1" pos="-1 0 0"/>
      <site name="thrust2" pos="1 0 0"/>
      <site name="imu" pos="0 0 0"/>
      <body name="rod" pos="0 0 0">
        <joint name="gamma" type="hinge" axis="0 -1 0"/>
        <!-- the cup: a point mass mc at distance l along the rod; the tiny
             inertia (1e-8 kg m^2 against mc l^2 = 1) only keeps MuJoCo's
             body well posed -->
        <inertial pos="0 0 1" mass="1" diaginertia="1e-8 1e-8 1e-8"/>
        <geom name="rod" class="visual" type="capsule" fromto="0 0 0 0 0 1" size="0.02"/>
        <!-- cup: half-width l/3, height 1.3 l, its base at the rod's end -->
        <geom name="cup_base" class="glass" type="box" pos="0 0 1.01" size="0.3333 0.12 0.01"/>
        <geom name="cup_wall_n" class="glass" type="box" pos="0.3333 0 1.65" size="0.01 0.12 0.65"/>
        <geom name="cup_wall_s" class="glass" type="box" pos="-0.3333 0 1.65" size="0.01 0.12 0.65"/>
        <site name="cup" pos="0 0 1"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="T1" class="thrust" site="thrust1"/>
    <motor name="T2" class="thrust" site="thrust2"/>
  </actuator>

  <sensor>
    <!-- specific force at the cup in the rod frame: +z points out of the cup's mouth -->
    <accelerometer name="cup_accelerometer" site="cup"/>
    <accelerometer name="accelerometer" site="imu"/>
    <gyro name="gyro" site="imu"/>
  </sensor>

  <keyframe>
    <!-- hover: each rotor carries (md + mc) g / 2 = 10 N -->
    <key name="hover" qpos="0 0 0 0" qvel="0 0 0 0" ctrl="10 10"/>
  </keyframe>
</mujoco>
