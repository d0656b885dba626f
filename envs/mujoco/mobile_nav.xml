<!-- Mobile-base navigation: a 5 m x 5 m room, an omnidirectional base with an ego camera, and
     three landmark slots. Each slot holds a door, a pillar and a crate; the env shows one of
     them (moving the others below the floor) and colours it at reset. Landmarks are visual
     only, so the robot is never physically trapped; the walls collide. -->
<mujoco model="uvla_mobile_nav">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="224" offheight="224"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.55 0.55 0.55" specular="0 0 0"/>
  </visual>
  <default>
    <default class="wall">
      <geom type="box" rgba="0.78 0.76 0.72 1"/>
    </default>
    <default class="landmark">
      <geom contype="0" conaffinity="0" rgba="1 0 0 1"/>
    </default>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="2.5 2.5 0.05" rgba="0.45 0.42 0.4 1"/>
    <geom name="wall_east" class="wall" pos="2.55 0 0.6" size="0.05 2.6 0.6"/>
    <geom name="wall_west" class="wall" pos="-2.55 0 0.6" size="0.05 2.6 0.6"/>
    <geom name="wall_north" class="wall" pos="0 2.55 0.6" size="2.6 0.05 0.6"/>
    <geom name="wall_south" class="wall" pos="0 -2.55 0.6" size="2.6 0.05 0.6"/>

    <body name="landmark_0" pos="1.5 -1 0">
      <geom name="landmark_0_door" class="landmark" type="box" pos="0 0 0.55" size="0.04 0.32 0.55"/>
      <geom name="landmark_0_pillar" class="landmark" type="cylinder" pos="0 0 0.45" size="0.16 0.45"/>
      <geom name="landmark_0_crate" class="landmark" type="box" pos="0 0 0.2" size="0.2 0.2 0.2"/>
    </body>
    <body name="landmark_1" pos="1.5 0 0">
      <geom name="landmark_1_door" class="landmark" type="box" pos="0 0 0.55" size="0.04 0.32 0.55"/>
      <geom name="landmark_1_pillar" class="landmark" type="cylinder" pos="0 0 0.45" size="0.16 0.45"/>
      <geom name="landmark_1_crate" class="landmark" type="box" pos="0 0 0.2" size="0.2 0.2 0.2"/>
    </body>
    <body name="landmark_2" pos="1.5 1 0">
      <geom name="landmark_2_door" class="landmark" type="box" pos="0 0 0.55" size="0.04 0.32 0.55"/>
      <geom name="landmark_2_pillar" class="landmark" type="cylinder" pos="0 0 0.45" size="0.16 0.45"/>
      <geom name="landmark_2_crate" class="landmark" type="box" pos="0 0 0.2" size="0.2 0.2 0.2"/>
    </body>

    <body name="base" pos="0 0 0">
      <joint name="base_x" type="slide" axis="1 0 0" damping="20"/>
      <joint name="base_y" type="slide" axis="0 1 0" damping="20"/>
      <joint name="base_yaw" type="hinge" axis="0 0 1" damping="2" armature="0.05"/>
      <inertial pos="0 0 0.15" mass="10" diaginertia="0.2 0.2 0.2"/>
      <geom name="chassis" type="cylinder" pos="0 0 0.1" size="0.2 0.08" rgba="0.2 0.2 0.25 1"/>
      <geom name="mast" type="cylinder" pos="0 0 0.3" size="0.03 0.14" contype="0" conaffinity="0" rgba="0.6 0.6 0.65 1"/>
      <geom name="head" type="box" pos="0.06 0 0.46" size="0.05 0.08 0.04" contype="0" conaffinity="0" rgba="0.9 0.9 0.9 1"/>
      <camera name="ego" pos="0.12 0 0.46" xyaxes="0 -1 0 0.12 0 1" fovy="95"/>
    </body>
  </worldbody>
  <actuator>
    <position name="base_x" joint="base_x" kp="6000" kv="450"/>
    <position name="base_y" joint="base_y" kp="6000" kv="450"/>
    <position name="base_yaw" joint="base_yaw" kp="150" kv="12"/>
  </actuator>
</mujoco>
