"""The formats decode reads, free of any shard writing: EVT3 events (`evt3`), Ouster packets (`ouster`) and
pcap captures (`ouster_pcap`), HEVC packets and MP4 files (`hevc`), CAN frames and DBC files (`can`)."""
