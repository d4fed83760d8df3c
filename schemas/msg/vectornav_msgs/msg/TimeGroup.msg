# vectornav_msgs/msg/TimeGroup, filled from CompositeData by the vectornav driver.
# timestartup: ns since VN boot. timesyncin: ns since the last SyncIn edge (resets at each edge).
std_msgs/Header header
uint16 group_fields
uint64 timestartup
uint64 timegps
uint64 gpstow
uint16 gpsweek
uint64 timesyncin
uint64 timegpspps
vectornav_msgs/TimeUTC timeutc
uint32 syncincnt
uint32 syncoutcnt
vectornav_msgs/TimeStatus timestatus
