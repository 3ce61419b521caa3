"""Scenarios: what drives the vehicle (driver model, manoeuvres, telemetry replay, the bicycle model)."""
