<!-- Dual-arm tabletop (ALOHA-like layout): two Cartesian arms with parallel grippers, the left
     one homed at x < 0 and the right one at x > 0 as seen from the ego camera. The scene holds
     the objects of both bimanual tasks (a handover block and a long bar, each with a distractor
     of the same shape);
     an env parks the objects it does not use off the table. Names are the contract with
     unified_vla/envs/bimanual.py; the table top is z = 0. -->
<mujoco model="uvla_bimanual">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <visual>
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
    <geom name="table" type="plane" size="0.45 0.3 0.01" rgba="0.62 0.55 0.45 1"/>
    <geom name="table_rim" class="visual" type="box" pos="0 0 -0.02" size="0.47 0.32 0.018" rgba="0.35 0.3 0.25 1"/>
    <camera name="ego" pos="0 -0.45 0.5" xyaxes="1 0 0 0 0.74 0.67" fovy="58"/>

    <body name="block_a" pos="-0.15 0 0.025">
      <freejoint name="block_a"/>
      <geom name="block_a" type="box" size="0.08 0.025 0.025" mass="0.1" friction="1.5 0.01 0.001" condim="4" rgba="1 0 0 1"/>
    </body>

    <body name="block_b" pos="0.15 0.1 0.025">
      <freejoint name="block_b"/>
      <geom name="block_b" type="box" size="0.08 0.025 0.025" mass="0.1" friction="1.5 0.01 0.001" condim="4" rgba="1 0 0 1"/>
    </body>

    <body name="bar_a" pos="0 -0.1 0.025">
      <freejoint name="bar_a"/>
      <geom name="bar_a" type="box" size="0.18 0.025 0.025" mass="0.3" friction="1.5 0.01 0.001" condim="4" rgba="1 0 0 1"/>
    </body>

    <body name="bar_b" pos="0 0.1 0.025">
      <freejoint name="bar_b"/>
      <geom name="bar_b" type="box" size="0.18 0.025 0.025" mass="0.3" friction="1.5 0.01 0.001" condim="4" rgba="1 0 0 1"/>
    </body>

    <body name="left_hand" pos="-0.2 0 0.025" gravcomp="1">
      <joint name="left_x" type="slide" axis="1 0 0" range="-0.12 0.32" damping="5" armature="0.05"/>
      <joint name="left_y" type="slide" axis="0 1 0" range="-0.2 0.2" damping="5" armature="0.05"/>
      <joint name="left_z" type="slide" axis="0 0 1" range="0 0.25" damping="5" armature="0.05"/>
      <inertial pos="0 0 0.08" mass="1" diaginertia="0.01 0.01 0.01"/>
      <geom name="left_palm" type="box" pos="0 0 0.075" size="0.03 0.05 0.008" rgba="0.2 0.2 0.22 1"/>
      <geom name="left_flange" class="visual" type="cylinder" pos="0 0 0.12" size="0.018 0.04" rgba="0.55 0.55 0.6 1"/>
      <geom name="left_link" class="visual" type="cylinder" pos="0 0 0.36" size="0.012 0.2" rgba="0.8 0.8 0.82 1"/>
      <camera name="cam_left_wrist" pos="0 -0.08 0.07" xyaxes="1 0 0 0 0.82 0.57" fovy="75"/>
      <body name="left_finger_left" pos="0 0.046 0.035" gravcomp="1">
        <joint name="left_finger_left" type="slide" axis="0 -1 0" range="0 0.04" damping="1" armature="0.01"/>
        <geom name="left_finger_left" type="box" size="0.012 0.006 0.035" mass="0.05" friction="2 0.02 0.002" condim="4" rgba="0.3 0.3 0.32 1"/>
      </body>
      <body name="left_finger_right" pos="0 -0.046 0.035" gravcomp="1">
        <joint name="left_finger_right" type="slide" axis="0 1 0" range="0 0.04" damping="1" armature="0.01"/>
        <geom name="left_finger_right" type="box" size="0.012 0.006 0.035" mass="0.05" friction="2 0.02 0.002" condim="4" rgba="0.3 0.3 0.32 1"/>
      </body>
    </body>

    <body name="right_hand" pos="0.2 0 0.025" gravcomp="1">
      <joint name="right_x" type="slide" axis="1 0 0" range="-0.32 0.12" damping="5" armature="0.05"/>
      <joint name="right_y" type="slide" axis="0 1 0" range="-0.2 0.2" damping="5" armature="0.05"/>
      <joint name="right_z" type="slide" axis="0 0 1" range="0 0.25" damping="5" armature="0.05"/>
      <inertial pos="0 0 0.08" mass="1" diaginertia="0.01 0.01 0.01"/>
      <geom name="right_palm" type="box" pos="0 0 0.075" size="0.03 0.05 0.008" rgba="0.22 0.2 0.2 1"/>
      <geom name="right_flange" class="visual" type="cylinder" pos="0 0 0.12" size="0.018 0.04" rgba="0.55 0.55 0.6 1"/>
      <geom name="right_link" class="visual" type="cylinder" pos="0 0 0.36" size="0.012 0.2" rgba="0.8 0.8 0.82 1"/>
      <camera name="cam_right_wrist" pos="0 -0.08 0.07" xyaxes="1 0 0 0 0.82 0.57" fovy="75"/>
      <body name="right_finger_left" pos="0 0.046 0.035" gravcomp="1">
        <joint name="right_finger_left" type="slide" axis="0 -1 0" range="0 0.04" damping="1" armature="0.01"/>
        <geom name="right_finger_left" type="box" size="0.012 0.006 0.035" mass="0.05" friction="2 0.02 0.002" condim="4" rgba="0.3 0.3 0.32 1"/>
      </body>
      <body name="right_finger_right" pos="0 -0.046 0.035" gravcomp="1">
        <joint name="right_finger_right" type="slide" axis="0 1 0" range="0 0.04" damping="1" armature="0.01"/>
        <geom name="right_finger_right" type="box" size="0.012 0.006 0.035" mass="0.05" friction="2 0.02 0.002" condim="4" rgba="0.3 0.3 0.32 1"/>
      </body>
    </body>
  </worldbody>
  <contact>
    <exclude body1="left_hand" body2="left_finger_left"/>
    <exclude body1="left_hand" body2="left_finger_right"/>
    <exclude body1="right_hand" body2="right_finger_left"/>
    <exclude body1="right_hand" body2="right_finger_right"/>
  </contact>
  <actuator>
    <position name="left_x" joint="left_x" kp="3000" kv="110" ctrlrange="-0.12 0.32"/>
    <position name="left_y" joint="left_y" kp="3000" kv="110" ctrlrange="-0.2 0.2"/>
    <position name="left_z" joint="left_z" kp="3000" kv="110" ctrlrange="0 0.25"/>
    <position name="left_finger_left" joint="left_finger_left" kp="300" kv="4" ctrlrange="0 0.04"/>
    <position name="left_finger_right" joint="left_finger_right" kp="300" kv="4" ctrlrange="0 0.04"/>
    <position name="right_x" joint="right_x" kp="3000" kv="110" ctrlrange="-0.32 0.12"/>
    <position name="right_y" joint="right_y" kp="3000" kv="110" ctrlrange="-0.2 0.2"/>
    <position name="right_z" joint="right_z" kp="3000" kv="110" ctrlrange="0 0.25"/>
    <position name="right_finger_left" joint="right_finger_left" kp="300" kv="4" ctrlrange="0 0.04"/>
    <position name="right_finger_right" joint="right_finger_right" kp="300" kv="4" ctrlrange="0 0.04"/>
  </actuator>
</mujoco>
