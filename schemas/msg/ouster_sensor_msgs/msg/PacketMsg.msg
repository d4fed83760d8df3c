# ouster_sensor_msgs/msg/PacketMsg: one raw Ouster UDP payload (lidar or IMU packet).
uint8[] buf
