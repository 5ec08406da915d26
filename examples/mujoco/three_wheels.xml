<!-- A small three-wheeled omni robot written for the example of docs/mujoco.md §4
     (not made by omnirobot's generator): a 3 kg base, wheels of radius 4 cm at 15 cm
     from the centre (body angles 30, 150, 270 deg, as the paper's robot), 8 passive
     rollers per wheel (ellipsoids, semi-axes 12 mm x 12 mm x sqrt(12 mm x 40 mm)).
     Its mapping is examples/mujoco/three_wheels.toml; run it with
       omnirobot run --config examples/mujoco/three_wheels.toml -->
<mujoco model="three-wheels">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.0005" integrator="implicitfast"/>
  <default>
    <geom solref="0.005 1" friction="1 0.005 0.0001"/>
    <default class="visual"><geom contype="0" conaffinity="0" rgba="0.3 0.3 0.35 1"/></default>
    <default class="wheel"><joint type="hinge" axis="0 1 0" damping="0.05" armature="0.002"/></default>
    <default class="roller">
      <joint type="hinge" axis="0 0 1" damping="1e-5" armature="1e-7"/>
      <geom type="ellipsoid" size="0.012 0.012 0.021909" mass="0.005" contype="1" conaffinity="0" rgba="0.9 0.5 0.1 1"/>
    </default>
  </default>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="10 10 0.1" rgba="0.8 0.8 0.8 1" contype="0" conaffinity="1"/>
    <body name="chassis" pos="0 0 0.04">
      <freejoint/>
      <inertial pos="0 0 0" mass="3" diaginertia="0.02 0.02 0.04"/>
      <geom class="visual" type="cylinder" size="0.13 0.01" pos="0 0 0.03" rgba="0.2 0.4 0.8 1"/>
      <body name="front_left" pos="0.12990 0.07500 0" euler="0 0 120">
        <joint name="front_left" class="wheel"/>
        <inertial pos="0 0 0" mass="0.12" diaginertia="4e-5 6e-5 4e-5"/>
        <geom class="visual" type="cylinder" size="0.025 0.008" zaxis="0 1 0"/>
        <body pos="-0.000000 0 -0.028000" zaxis="1.000000 0 -0.000000"><joint class="roller"/><geom class="roller"/></body>
        <body pos="-0.019799 0 -0.019799" zaxis="0.707107 0 -0.707107"><joint class="roller"/><geom class="roller"/></body>
        <body pos="-0.028000 0 -0.000000" zaxis="0.000000 0 -1.000000"><joint class="roller"/><geom class="roller"/></body>
        <body pos="-0.019799 0 0.019799" zaxis="-0.707107 0 -0.707107"><joint class="roller"/><geom class="roller"/></body>
        <body pos="-0.000000 0 0.028000" zaxis="-1.000000 0 -0.000000"><joint class="roller"/><geom class="roller"/></body>
        <body pos="0.019799 0 0.019799" zaxis="-0.707107 0 0.707107"><joint class="roller"/><geom class="roller"/></body>
        <body pos="0.028000 0 0.000000" zaxis="-0.000000 0 1.000000"><joint class="roller"/><geom class="roller"/></body>
        <body pos="0.019799 0 -0.019799" zaxis="0.707107 0 0.707107"><joint class="roller"/><geom class="roller"/></body>
      </body>
      <body name="front_right" pos="-0.12990 0.07500 0" euler="0 0 240">
        <joint name="front_right" class="wheel"/>
        <inertial pos="0 0 0" mass="0.12" diaginertia="4e-5 6e-5 4e-5"/>
        <geom class="visual" type="cylinder" size="0.025 0.008" zaxis="0 1 0"/>
        <body pos="-0.000000 0 -0.028000" zaxis="1.000000 0 -0.000000"><joint class="roller"/><geom class="roller"/></body>
        <body pos="-0.019799 0 -0.019799" zaxis="0.707107 0 -0.707107"><joint class="roller"/><geom class="roller"/></body>
        <body pos="-0.028000 0 -0.000000" zaxis="0.000000 0 -1.000000"><joint class="roller"/><geom class="roller"/></body>
        <body pos="-0.019799 0 0.019799" zaxis="-0.707107 0 -0.707107"><joint class="roller"/><geom class="roller"/></body>
        <body pos="-0.000000 0 0.028000" zaxis="-1.000000 0 -0.000000"><joint class="roller"/><geom class="roller"/></body>
        <body pos="0.019799 0 0.019799" zaxis="-0.707107 0 0.707107"><joint class="roller"/><geom class="roller"/></body>
        <body pos="0.028000 0 0.000000" zaxis="-0.000000 0 1.000000"><joint class="roller"/><geom class="roller"/></body>
        <body pos="0.019799 0 -0.019799" zaxis="0.707107 0 0.707107"><joint class="roller"/><geom class="roller"/></body>
      </body>
      <body name="back" pos="-0.00000 -0.15000 0" euler="0 0 0">
        <joint name="back" class="wheel"/>
        <inertial pos="0 0 0" mass="0.12" diaginertia="4e-5 6e-5 4e-5"/>
        <geom class="visual" type="cylinder" size="0.025 0.008" zaxis="0 1 0"/>
        <body pos="-0.000000 0 -0.028000" zaxis="1.000000 0 -0.000000"><joint class="roller"/><geom class="roller"/></body>
        <body pos="-0.019799 0 -0.019799" zaxis="0.707107 0 -0.707107"><joint class="roller"/><geom class="roller"/></body>
        <body pos="-0.028000 0 -0.000000" zaxis="0.000000 0 -1.000000"><joint class="roller"/><geom class="roller"/></body>
        <body pos="-0.019799 0 0.019799" zaxis="-0.707107 0 -0.707107"><joint class="roller"/><geom class="roller"/></body>
        <body pos="-0.000000 0 0.028000" zaxis="-1.000000 0 -0.000000"><joint class="roller"/><geom class="roller"/></body>
        <body pos="0.019799 0 0.019799" zaxis="-0.707107 0 0.707107"><joint class="roller"/><geom class="roller"/></body>
        <body pos="0.028000 0 0.000000" zaxis="-0.000000 0 1.000000"><joint class="roller"/><geom class="roller"/></body>
        <body pos="0.019799 0 -0.019799" zaxis="0.707107 0 0.707107"><joint class="roller"/><geom class="roller"/></body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <!-- gear = torque per volt: ctrl is the wheel voltage u (command = "ctrl") -->
    <motor name="m_front_left" joint="front_left" gear="0.3"/>
    <motor name="m_front_right" joint="front_right" gear="0.3"/>
    <motor name="m_back" joint="back" gear="0.3"/>
  </actuator>
</mujoco>
