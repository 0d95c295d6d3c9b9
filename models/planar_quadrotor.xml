<!--
  The course's planar quadrotor (DESIGN.md, "Planar quadrotor").

  Coordinates: MuJoCo x is the course's x, MuJoCo z is the course's y (up).
  Degrees of freedom: slide x [m], slide z [m], hinge theta [rad] about -y, so
  that positive theta is counter-clockwise seen with y up and the body up-axis
  is (-sin theta, cos theta), exactly the course's sign convention.

  Units: SI (m, kg, s, N).  The numbers below are the ilqr2022 parameter set;
  quadsim.plant rewrites mass, pitch inertia, rotor arm, thrust range, gravity
  and timestep from the parameter dataclass through mujoco.MjSpec before
  compiling, so one file serves every parameter set.
-->
<mujoco model="planar_quadrotor">
  <compiler angle="radian" autolimits="true"/>

  <!-- RK4 at 1 ms: see quadsim/plant.py for the choice and its check. -->
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>

  <default>
    <default class="quad">
      <geom contype="0" conaffinity="0" density="0"/>
      <default class="visual">
        <geom group="2" rgba="0.2 0.2 0.25 1"/>
      </default>
      <default class="rotor">
        <geom type="cylinder" size="0.06 0.005" group="2" rgba="0.8 0.3 0.2 0.6"/>
      </default>
      <!-- thrust along the rotor site's z axis (the body up-axis), in [N] -->
      <default class="thrust">
        <motor gear="0 0 1 0 0 0" ctrlrange="0 10"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light pos="0 -4 4" dir="0 1 -1" directional="true"/>
    <body name="quad" pos="0 0 0" childclass="quad">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 0 1"/>
      <joint name="theta" type="hinge" axis="0 -1 0"/>
      <!-- mass [kg] and principal inertia [kg m^2]; the y entry is the pitch inertia I -->
      <inertial pos="0 0 0" mass="0.6" diaginertia="0.15 0.15 0.15"/>
      <geom name="body" class="visual" type="box" size="0.2 0.03 0.02"/>
      <geom name="rotor1" class="rotor" pos="0.2 0 0.03"/>
      <geom name="rotor2" class="rotor" pos="-0.2 0 0.03"/>
      <!-- rotor 1 sits at +r along the body x axis, rotor 2 at -r [m] -->
      <site name="thrust1" pos="0.2 0 0"/>
      <site name="thrust2" pos="-0.2 0 0"/>
      <site name="imu" pos="0 0 0"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="u1" class="thrust" site="thrust1"/>
    <motor name="u2" class="thrust" site="thrust2"/>
  </actuator>

  <sensor>
    <accelerometer name="accelerometer" site="imu"/>
    <gyro name="gyro" site="imu"/>
  </sensor>

  <keyframe>
    <!-- hover: each rotor carries m g / 2 = 0.6 * 9.81 / 2 N -->
    <key name="hover" qpos="0 0 0" qvel="0 0 0" ctrl="2.943 2.943"/>
  </keyframe>
</mujoco>
