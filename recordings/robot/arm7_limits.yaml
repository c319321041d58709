# Joint limits of the shipped 7-DoF arm (arm7.urdf), in ros2_control's joint_limits.yaml format.
# Velocities: KUKA's published joint speeds of the LBR iiwa 14 R820 (85/85/100/75/130/135/135 deg/s),
# the same as the URDF. KUKA publishes no acceleration or jerk limits; the accelerations are the
# 10 rad/s^2 that the LBR iiwa 14 MoveIt configuration of lbr_fri_ros2_stack uses for planning.
joint_limits:
  joint_1: {has_velocity_limits: true, max_velocity: 1.483530, has_acceleration_limits: true, max_acceleration: 10.0, has_jerk_limits: false}
  joint_2: {has_velocity_limits: true, max_velocity: 1.483530, has_acceleration_limits: true, max_acceleration: 10.0, has_jerk_limits: false}
  joint_3: {has_velocity_limits: true, max_velocity: 1.745329, has_acceleration_limits: true, max_acceleration: 10.0, has_jerk_limits: false}
  joint_4: {has_velocity_limits: true, max_velocity: 1.308997, has_acceleration_limits: true, max_acceleration: 10.0, has_jerk_limits: false}
  joint_5: {has_velocity_limits: true, max_velocity: 2.268928, has_acceleration_limits: true, max_acceleration: 10.0, has_jerk_limits: false}
  joint_6: {has_velocity_limits: true, max_velocity: 2.356194, has_acceleration_limits: true, max_acceleration: 10.0, has_jerk_limits: false}
  joint_7: {has_velocity_limits: true, max_velocity: 2.356194, has_acceleration_limits: true, max_acceleration: 10.0, has_jerk_limits: false}
