# event_camera_msgs/msg/EventPacket (ros-event-camera/event_camera_msgs, msg_ros2).
# For encoding "evt3" the sensor time must be recovered by decoding the words; time_base is unused.
std_msgs/Header header
uint32 height
uint32 width
uint64 seq
uint64 time_base
string encoding
bool is_bigendian
uint8[] events
