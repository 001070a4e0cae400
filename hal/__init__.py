"""Hardware abstraction layer (execution issue): lifecycle interface and backends (sim, mk2 serial)."""
