"""Stream writers of the decode stage: one per message kind, each turning its topics' messages into shards
(`events`, `lidar`, `video`, `can`, `tables`), all following `protocol`; `column_buffers` batches their rows
for Parquet and `topic_stats` keeps their per-topic counts, gaps and skipped messages."""
