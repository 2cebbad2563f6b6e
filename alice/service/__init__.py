"""The onboard service: daemon wiring, coverage worker, telemetry, control API, persistence."""
