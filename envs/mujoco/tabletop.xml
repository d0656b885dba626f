<!-- Single-arm tabletop: a Cartesian (gantry) arm with a parallel gripper over a table with two
     cubes and two target squares. Colours and positions are set by the env at reset; the names
     below are the contract with unified_vla/envs/tabletop.py. Table top is z = 0. -->
<mujoco model="uvla_tabletop">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <visual>
    <!-- no shadow map, no MSAA: ~1-3 ms a frame on the software renderer instead of ~55 ms -->
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="224" offheight="224"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6" specular="0 0 0"/>
  </visual>
  <default>
    <geom solref="0.005 1" solimp="0.95 0.99 0.001"/>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
  </default>
  <worldbody>
    <geom name="table" type="plane" size="0.4 0.4 0.01" rgba="0.62 0.55 0.45 1"/>
    <geom name="table_rim" class="visual" type="box" pos="0 0 -0.02" size="0.42 0.42 0.018" rgba="0.35 0.3 0.25 1"/>
    <camera name="third_person" pos="0 -0.42 0.46" xyaxes="1 0 0 0 0.74 0.67" fovy="40"/>

    <body name="pad_a" pos="0.1 0.1 0">
      <geom name="pad_a" class="visual" type="box" size="0.05 0.05 0.0015" pos="0 0 0.0015" rgba="0 1 0 1"/>
    </body>
    <body name="pad_b" pos="-0.1 0.1 0">
      <geom name="pad_b" class="visual" type="box" size="0.05 0.05 0.0015" pos="0 0 0.0015" rgba="0 1 1 1"/>
    </body>

    <body name="cube_a" pos="0.1 -0.1 0.025">
      <freejoint name="cube_a"/>
      <geom name="cube_a" type="box" size="0.025 0.025 0.025" mass="0.05" friction="1.5 0.01 0.001" condim="4" rgba="1 0 0 1"/>
    </body>
    <body name="cube_b" pos="-0.1 -0.1 0.025">
      <freejoint name="cube_b"/>
      <geom name="cube_b" type="box" size="0.025 0.025 0.025" mass="0.05" friction="1.5 0.01 0.001" condim="4" rgba="0 0 1 1"/>
    </body>

    <!-- the hand frame origin is the grasp point between the fingertips -->
    <body name="hand" pos="0 0 0.025" gravcomp="1">
      <joint name="arm_x" type="slide" axis="1 0 0" range="-0.2 0.2" damping="5" armature="0.05"/>
      <joint name="arm_y" type="slide" axis="0 1 0" range="-0.2 0.2" damping="5" armature="0.05"/>
      <joint name="arm_z" type="slide" axis="0 0 1" range="0 0.25" damping="5" armature="0.05"/>
      <inertial pos="0 0 0.08" mass="1" diaginertia="0.01 0.01 0.01"/>
      <geom name="palm" type="box" pos="0 0 0.075" size="0.03 0.05 0.008" rgba="0.2 0.2 0.22 1"/>
      <geom name="flange" class="visual" type="cylinder" pos="0 0 0.12" size="0.018 0.04" rgba="0.55 0.55 0.6 1"/>
      <geom name="link" class="visual" type="cylinder" pos="0 0 0.36" size="0.012 0.2" rgba="0.8 0.8 0.82 1"/>
      <camera name="cam_wrist" pos="0 -0.08 0.07" xyaxes="1 0 0 0 0.82 0.57" fovy="75"/>
      <body name="finger_left" pos="0 0.046 0.035" gravcomp="1">
        <joint name="arm_finger_left" type="slide" axis="0 -1 0" range="0 0.04" damping="1" armature="0.01"/>
        <geom name="finger_left" type="box" size="0.012 0.006 0.035" mass="0.05" friction="2 0.02 0.002" condim="4" rgba="0.3 0.3 0.32 1"/>
      </body>
      <body name="finger_right" pos="0 -0.046 0.035" gravcomp="1">
        <joint name="arm_finger_right" type="slide" axis="0 1 0" range="0 0.04" damping="1" armature="0.01"/>
        <geom name="finger_right" type="box" size="0.012 0.006 0.035" mass="0.05" friction="2 0.02 0.002" condim="4" rgba="0.3 0.3 0.32 1"/>
      </body>
    </body>
  </worldbody>
  <contact>
    <exclude body1="hand" body2="finger_left"/>
    <exclude body1="hand" body2="finger_right"/>
  </contact>
  <actuator>
    <position name="arm_x" joint="arm_x" kp="3000" kv="110" ctrlrange="-0.2 0.2"/>
    <position name="arm_y" joint="arm_y" kp="3000" kv="110" ctrlrange="-0.2 0.2"/>
    <position name="arm_z" joint="arm_z" kp="3000" kv="110" ctrlrange="0 0.25"/>
    <position name="arm_finger_left" joint="arm_finger_left" kp="300" kv="4" ctrlrange="0 0.04"/>
    <position name="arm_finger_right" joint="arm_finger_right" kp="300" kv="4" ctrlrange="0 0.04"/>
  </actuator>
</mujoco>
