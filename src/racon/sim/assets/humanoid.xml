<!--
  The DeepMimic humanoid for MuJoCo, written for this project.

  Facts taken from the DeepMimic humanoid (pybullet_data/humanoid/humanoid.urdf, which is
  modelled at 4x scale and loaded with scale 0.25; the numbers here are in metres):
  joint offsets, collision shapes and sizes, body masses (45 kg in all), and the knee and
  elbow ranges. Axes are MuJoCo's: Z up, the character faces +X, +Y is its left.

  Each spherical joint of DeepMimic is three hinges, listed in the order x, z, y: for every
  joint the middle hinge is the axis with the smallest human range of motion (the twist
  about the bone, or the lateral tilt of torso and head), so the singular configuration of
  the decomposition (middle angle = ±90°) lies outside the motions we import.
  28 actuated degrees of freedom: 8 spherical joints × 3 + knees and elbows.

  Control: position actuators (PD) with stiffness kp as the actuator gain and the derivative
  term as joint damping, so that damping stays implicit (stable with implicitfast) and the
  torque limit (forcerange) clips only the spring term. Gains and torque limits follow the
  DeepMimic humanoid's PD settings except at the ankles: DeepMimic's stable PD is implicit,
  MuJoCo's servo stiffness is not. With DeepMimic's ankle gain a standing pose whose centre
  of mass is 6 cm ahead of the ankles deflects the ankles until the weight reaches the toes
  (deflection = m·g·d / (k − m·g·h)), and a stiffer servo on the light foot oscillates at
  120 Hz unless the ankle carries more armature. docs/humanoid.md has the measurements.
-->
<mujoco model="racon_humanoid">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.008333333333" integrator="implicitfast" iterations="20" ls_iterations="10">
    <flag energy="disable"/>
  </option>
  <size memory="2M"/>

  <default>
    <joint type="hinge" armature="0.02" limited="true" solreflimit="0.02 1"/>
    <geom contype="1" conaffinity="0" condim="3" friction="0.9 0.02 0.01" rgba="0.72 0.74 0.78 1"/>
    <position ctrllimited="false" forcelimited="true"/>
    <default class="abdomen">
      <joint damping="100"/>
      <position kp="1000" forcerange="-200 200"/>
    </default>
    <default class="neck">
      <joint damping="10"/>
      <position kp="100" forcerange="-50 50"/>
    </default>
    <default class="shoulder">
      <joint damping="40"/>
      <position kp="400" forcerange="-100 100"/>
    </default>
    <default class="elbow">
      <joint damping="30"/>
      <position kp="300" forcerange="-60 60"/>
    </default>
    <default class="hip">
      <joint damping="50"/>
      <position kp="500" forcerange="-200 200"/>
    </default>
    <default class="knee">
      <joint damping="50"/>
      <position kp="500" forcerange="-150 150"/>
    </default>
    <default class="ankle">
      <!-- Twice DeepMimic's stiffness and 5x the armature: see the note above. -->
      <joint damping="60" armature="0.1"/>
      <position kp="800" forcerange="-150 150"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.27 0.30" rgb2="0.32 0.34 0.37"
             width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.1"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 0 6" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.1" material="grid" contype="0" conaffinity="1"/>

    <body name="pelvis" pos="0 0 0.9">
      <freejoint name="root"/>
      <light name="spot" mode="trackcom" pos="0 -4 4" dir="0 1 -1"/>
      <geom name="pelvis" type="sphere" pos="0 0 0.07" size="0.09" mass="6"/>

      <body name="torso" pos="0 0 0.236151">
        <joint name="abdomen_x" class="abdomen" axis="1 0 0" range="-60 60"/>
        <joint name="abdomen_z" class="abdomen" axis="0 0 1" range="-60 60"/>
        <joint name="abdomen_y" class="abdomen" axis="0 1 0" range="-60 90"/>
        <geom name="torso" type="sphere" pos="0 0 0.12" size="0.11" mass="14"/>

        <body name="head" pos="0 0 0.223894">
          <joint name="neck_x" class="neck" axis="1 0 0" range="-60 60"/>
          <joint name="neck_z" class="neck" axis="0 0 1" range="-80 80"/>
          <joint name="neck_y" class="neck" axis="0 1 0" range="-75 80"/>
          <geom name="head" type="sphere" pos="0 0 0.175" size="0.1025" mass="2"/>
        </body>

        <body name="right_upper_arm" pos="-0.02405 -0.18311 0.2435">
          <joint name="right_shoulder_x" class="shoulder" axis="1 0 0" range="-180 60"/>
          <joint name="right_shoulder_z" class="shoulder" axis="0 0 1" range="-90 90"/>
          <joint name="right_shoulder_y" class="shoulder" axis="0 1 0" range="-180 90"/>
          <geom name="right_upper_arm" type="capsule" fromto="0 0 -0.05 0 0 -0.23" size="0.045" mass="1.5"/>

          <body name="right_lower_arm" pos="0 0 -0.274788">
            <joint name="right_elbow" class="elbow" axis="0 1 0" range="-160 0"/>
            <geom name="right_lower_arm" type="capsule" fromto="0 0 -0.0525 0 0 -0.1875" size="0.04" mass="1"/>

            <body name="right_hand" pos="0 0 -0.258947">
              <geom name="right_hand" type="sphere" size="0.04" mass="0.5"/>
            </body>
          </body>
        </body>

        <body name="left_upper_arm" pos="-0.02405 0.18311 0.2435">
          <joint name="left_shoulder_x" class="shoulder" axis="1 0 0" range="-60 180"/>
          <joint name="left_shoulder_z" class="shoulder" axis="0 0 1" range="-90 90"/>
          <joint name="left_shoulder_y" class="shoulder" axis="0 1 0" range="-180 90"/>
          <geom name="left_upper_arm" type="capsule" fromto="0 0 -0.05 0 0 -0.23" size="0.045" mass="1.5"/>

          <body name="left_lower_arm" pos="0 0 -0.274788">
            <joint name="left_elbow" class="elbow" axis="0 1 0" range="-160 0"/>
            <geom name="left_lower_arm" type="capsule" fromto="0 0 -0.0525 0 0 -0.1875" size="0.04" mass="1"/>

            <body name="left_hand" pos="0 0 -0.258947">
              <geom name="left_hand" type="sphere" size="0.04" mass="0.5"/>
            </body>
          </body>
        </body>
      </body>

      <body name="right_thigh" pos="0 -0.084887 0">
        <joint name="right_hip_x" class="hip" axis="1 0 0" range="-120 45"/>
        <joint name="right_hip_z" class="hip" axis="0 0 1" range="-60 60"/>
        <joint name="right_hip_y" class="hip" axis="0 1 0" range="-150 45"/>
        <geom name="right_thigh" type="capsule" fromto="0 0 -0.06 0 0 -0.36" size="0.055" mass="4.5"/>

        <body name="right_shin" pos="0 0 -0.421546">
          <joint name="right_knee" class="knee" axis="0 1 0" range="0 160"/>
          <geom name="right_shin" type="capsule" fromto="0 0 -0.045 0 0 -0.355" size="0.05" mass="3"/>

          <body name="right_foot" pos="0 0 -0.40987">
            <joint name="right_ankle_x" class="ankle" axis="1 0 0" range="-45 45"/>
            <joint name="right_ankle_z" class="ankle" axis="0 0 1" range="-60 60"/>
            <joint name="right_ankle_y" class="ankle" axis="0 1 0" range="-90 90"/>
            <geom name="right_foot" type="box" pos="0.045 0 -0.0225" size="0.0885 0.045 0.0275" mass="1"/>
          </body>
        </body>
      </body>

      <body name="left_thigh" pos="0 0.084887 0">
        <joint name="left_hip_x" class="hip" axis="1 0 0" range="-45 120"/>
        <joint name="left_hip_z" class="hip" axis="0 0 1" range="-60 60"/>
        <joint name="left_hip_y" class="hip" axis="0 1 0" range="-150 45"/>
        <geom name="left_thigh" type="capsule" fromto="0 0 -0.06 0 0 -0.36" size="0.055" mass="4.5"/>

        <body name="left_shin" pos="0 0 -0.421546">
          <joint name="left_knee" class="knee" axis="0 1 0" range="0 160"/>
          <geom name="left_shin" type="capsule" fromto="0 0 -0.045 0 0 -0.355" size="0.05" mass="3"/>

          <body name="left_foot" pos="0 0 -0.40987">
            <joint name="left_ankle_x" class="ankle" axis="1 0 0" range="-45 45"/>
            <joint name="left_ankle_z" class="ankle" axis="0 0 1" range="-60 60"/>
            <joint name="left_ankle_y" class="ankle" axis="0 1 0" range="-90 90"/>
            <geom name="left_foot" type="box" pos="0.045 0 -0.0225" size="0.0885 0.045 0.0275" mass="1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="abdomen_x" joint="abdomen_x" class="abdomen"/>
    <position name="abdomen_z" joint="abdomen_z" class="abdomen"/>
    <position name="abdomen_y" joint="abdomen_y" class="abdomen"/>
    <position name="neck_x" joint="neck_x" class="neck"/>
    <position name="neck_z" joint="neck_z" class="neck"/>
    <position name="neck_y" joint="neck_y" class="neck"/>
    <position name="right_shoulder_x" joint="right_shoulder_x" class="shoulder"/>
    <position name="right_shoulder_z" joint="right_shoulder_z" class="shoulder"/>
    <position name="right_shoulder_y" joint="right_shoulder_y" class="shoulder"/>
    <position name="right_elbow" joint="right_elbow" class="elbow"/>
    <position name="left_shoulder_x" joint="left_shoulder_x" class="shoulder"/>
    <position name="left_shoulder_z" joint="left_shoulder_z" class="shoulder"/>
    <position name="left_shoulder_y" joint="left_shoulder_y" class="shoulder"/>
    <position name="left_elbow" joint="left_elbow" class="elbow"/>
    <position name="right_hip_x" joint="right_hip_x" class="hip"/>
    <position name="right_hip_z" joint="right_hip_z" class="hip"/>
    <position name="right_hip_y" joint="right_hip_y" class="hip"/>
    <position name="right_knee" joint="right_knee" class="knee"/>
    <position name="right_ankle_x" joint="right_ankle_x" class="ankle"/>
    <position name="right_ankle_z" joint="right_ankle_z" class="ankle"/>
    <position name="right_ankle_y" joint="right_ankle_y" class="ankle"/>
    <position name="left_hip_x" joint="left_hip_x" class="hip"/>
    <position name="left_hip_z" joint="left_hip_z" class="hip"/>
    <position name="left_hip_y" joint="left_hip_y" class="hip"/>
    <position name="left_knee" joint="left_knee" class="knee"/>
    <position name="left_ankle_x" joint="left_ankle_x" class="ankle"/>
    <position name="left_ankle_z" joint="left_ankle_z" class="ankle"/>
    <position name="left_ankle_y" joint="left_ankle_y" class="ankle"/>
  </actuator>
</mujoco>
