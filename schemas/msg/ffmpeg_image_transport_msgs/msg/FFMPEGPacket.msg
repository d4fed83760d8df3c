# ffmpeg_image_transport_msgs/msg/FFMPEGPacket: one encoded video packet (Annex-B for hevc).
# encoding: "codec;av_source_pix_fmt;cv_bridge_target;ros_encoding" (older bags: the encoder name).
# flags: bit 0 = keyframe.
std_msgs/Header header
int32 width
int32 height
string encoding
uint64 pts
uint8 flags
bool is_bigendian
uint8[] data
