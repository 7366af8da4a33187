"""The running controller: the fixed-rate loop, the supervisor, telemetry and records, the
runner (config + backend + loop), real-time set-up, logging, the live stream, the latency
measurement and the soak."""
