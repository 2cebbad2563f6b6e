"""The telemetry contract and the robot-side Zenoh publisher.

The contract is the records, their JSON Schema and the key expressions.
"""
