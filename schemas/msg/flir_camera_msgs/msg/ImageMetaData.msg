# flir_camera_msgs/msg/ImageMetaData, OctoSense fork with line_status.
# camera_time: chunk timestamp in ns, camera clock. exposure_time, max_exposure_time: microseconds.
# line_status: ExposureEndLineStatusAll; bit 2 = Line2 = coded PPS. gain: dB.
std_msgs/Header header
uint64 camera_time
int16 brightness
uint32 exposure_time
uint32 max_exposure_time
uint8 line_status
float32 gain
