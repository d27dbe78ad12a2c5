"""Scenario and family files: loading, validation, and conversion to a batch of the simulator."""
