<!-- offdyn Walker2d: the physics of Gymnasium's Walker2d-v4 (walker2d.xml), written for offdyn.
     Visual-only elements are left out; every physical parameter matches the Gymnasium model
     (note the left foot's friction of 1.9 against 0.9 elsewhere), and
     scripts/oracle/compare_models.py checks the compiled models field by field.
     Actuators are named after their joints so that variants can address them. -->
<mujoco model="walker2d">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option timestep="0.002" integrator="RK4"/>
  <default>
    <joint limited="true" armature="0.01" damping=".1"/>
    <geom type="capsule" contype="1" conaffinity="0" condim="3" density="1000" friction="0.9 .1 .1"/>
    <motor ctrllimited="true" ctrlrange="-1.0 1.0" gear="100"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" pos="0 0 0" size="40 40 40" conaffinity="1" friction=".7 .1 .1"/>
    <body name="torso" pos="0 0 1.25">
      <joint name="rootx" type="slide" axis="1 0 0" pos="0 0 -1.25" limited="false" armature="0" damping="0" stiffness="0"/>
      <joint name="rootz" type="slide" axis="0 0 1" pos="0 0 -1.25" ref="1.25" limited="false" armature="0" damping="0" stiffness="0"/>
      <joint name="rooty" type="hinge" axis="0 1 0" pos="0 0 0" limited="false" armature="0" damping="0" stiffness="0"/>
      <geom name="torso_geom" size="0.05 0.19999999999999996"/>
      <!-- right leg -->
      <body name="thigh" pos="0 0 -0.19999999999999996">
        <joint name="thigh_joint" type="hinge" axis="0 -1 0" pos="0 0 0" range="-150 0"/>
        <geom name="thigh_geom" pos="0 0 -0.22500000000000009" size="0.05 0.22500000000000003"/>
        <body name="leg" pos="0 0 -0.70000000000000007">
          <joint name="leg_joint" type="hinge" axis="0 -1 0" pos="0 0 0.25" range="-150 0"/>
          <geom name="leg_geom" size="0.04 0.25"/>
          <body name="foot" pos="0.2 0 -0.35">
            <joint name="foot_joint" type="hinge" axis="0 -1 0" pos="-0.2 0 0.1" range="-45 45"/>
            <geom name="foot_geom" pos="-0.1 0 0.1" quat="0.70710678118654757 0 -0.70710678118654746 0"
                  size="0.06 0.1"/>
          </body>
        </body>
      </body>
      <!-- left leg: the same geometry, its own names, a grippier foot -->
      <body name="thigh_left" pos="0 0 -0.19999999999999996">
        <joint name="thigh_left_joint" type="hinge" axis="0 -1 0" pos="0 0 0" range="-150 0"/>
        <geom name="thigh_left_geom" pos="0 0 -0.22500000000000009" size="0.05 0.22500000000000003"/>
        <body name="leg_left" pos="0 0 -0.70000000000000007">
          <joint name="leg_left_joint" type="hinge" axis="0 -1 0" pos="0 0 0.25" range="-150 0"/>
          <geom name="leg_left_geom" size="0.04 0.25"/>
          <body name="foot_left" pos="0.2 0 -0.35">
            <joint name="foot_left_joint" type="hinge" axis="0 -1 0" pos="-0.2 0 0.1" range="-45 45"/>
            <geom name="foot_left_geom" pos="-0.1 0 0.1" quat="0.70710678118654757 0 -0.70710678118654746 0"
                  size="0.06 0.1" friction="1.9"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="thigh_joint" joint="thigh_joint"/>
    <motor name="leg_joint" joint="leg_joint"/>
    <motor name="foot_joint" joint="foot_joint"/>
    <motor name="thigh_left_joint" joint="thigh_left_joint"/>
    <motor name="leg_left_joint" joint="leg_left_joint"/>
    <motor name="foot_left_joint" joint="foot_left_joint"/>
  </actuator>
</mujoco>
