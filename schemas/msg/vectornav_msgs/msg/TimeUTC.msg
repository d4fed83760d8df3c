# vectornav_msgs/msg/TimeUTC
int8 year
uint8 month
uint8 day
uint8 hour
uint8 min
uint8 sec
uint16 ms
