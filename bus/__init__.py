"""Zenoh bus: session factory, topics, typed messages and codec, lockstep/realtime timing."""
