# vectornav_msgs/msg/TimeStatus (assumed layout: the three status bits of the VN TimeStatus byte).
uint8 time_ok
uint8 date_ok
uint8 utctime_ok
