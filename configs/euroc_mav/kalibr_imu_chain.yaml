%YAML:1.0
# EuRoC MAV: ADIS16448 at 200 Hz.
# Kalibr IMU chain: continuous-time noise densities and bias random walks.
# Only imu0 is read. IMU intrinsics (Tw, Ta, Tg, R_IMUto*) are not estimated by openvins_py.

imu0:
  T_i_b:  # IMU to body frame (identity: the IMU is the body)
    - [1.0, 0.0, 0.0, 0.0]
    - [0.0, 1.0, 0.0, 0.0]
    - [0.0, 0.0, 1.0, 0.0]
    - [0.0, 0.0, 0.0, 1.0]
  accelerometer_noise_density: 2.0000e-3  # [m/s^2/sqrt(Hz)] accel white noise
  accelerometer_random_walk: 3.0000e-3    # [m/s^3/sqrt(Hz)] accel bias diffusion
  gyroscope_noise_density: 1.6968e-04      # [rad/s/sqrt(Hz)] gyro white noise
  gyroscope_random_walk: 1.9393e-05        # [rad/s^2/sqrt(Hz)] gyro bias diffusion
  rostopic: /imu0
  time_offset: 0.0
  update_rate: 200.0  # [Hz]
  model: "kalibr"  # kalibr | calibrated | rpng (intrinsics are identity here)
