# ouster_http_node/msg/TimeStatus: a poll of the sensor's /api/v1/time/sensor endpoint. No header.
# timestamp_time: ns, sensor clock.
builtin_interfaces/Time stamp
uint64 timestamp_time
bool sync_pulse_locked
uint64 diagnostics_count
uint64 diagnostics_count_unfiltered
uint64 time_options_sync_pulse_in
