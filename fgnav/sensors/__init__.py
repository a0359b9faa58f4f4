"""Sensor error models: IMU (gyro, accelerometer) and star tracker."""
