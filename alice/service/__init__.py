"""The onboard daemon: task graph, stages, worker-process coverage, persistence, systemd."""
