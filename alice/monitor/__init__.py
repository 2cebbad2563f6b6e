"""The remote monitoring client: dashboard and recordings.

It imports the telemetry contract and nothing of the daemon (tests/test_import_rules.py).
"""
